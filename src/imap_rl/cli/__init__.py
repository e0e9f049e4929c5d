"""The ``imap-rl`` command line (:mod:`.app`), generated from the typed configs (:mod:`.options`)."""

from .app import app, main

# the commands register themselves on ``app``, in the order ``imap-rl --help`` lists them
from . import evaluation, attacks, studies, victims, zoo  # noqa: E402, F401, I001  isort: skip

__all__ = ["app", "main"]
