"""imap-rl: black-box adversarial policies (IMAP, DSN 2024) on Gymnasium and MuJoCo."""

__version__ = "0.1.0"
