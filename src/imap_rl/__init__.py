"""imap-rl: black-box adversarial policies (IMAP, DSN 2024) on Gymnasium and MuJoCo."""
import os as _os

# MuJoCo picks its OpenGL backend when first imported; without a display, render offscreen with EGL.
if not _os.environ.get("DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
