"""The one exception type users see: a message that says what is wrong and how to fix it."""


class ImapError(Exception):
    """A user-facing error; the CLI prints its message on one line and exits with code 2."""
