"""The ``imap-rl`` command line (:mod:`.app`), generated from the typed configs (:mod:`.options`)."""

from .app import app, main

__all__ = ["app", "main"]
