"""The public victim zoo: a sha256-pinned manifest, local lookup, verification and download."""

from .fetch import fetch
from .manifest import ZooEntry, entries, find_entry, read_verified, resolve_alias, victim_aliases, zoo_dirs

__all__ = ["ZooEntry", "entries", "fetch", "find_entry", "read_verified", "resolve_alias", "victim_aliases", "zoo_dirs"]
