"""The public victim zoo: a sha256-pinned manifest, local lookup, verification and download."""
from .manifest import ZooEntry, entries, find_entry, read_verified, resolve_alias, victim_aliases, zoo_dirs
from .fetch import fetch

__all__ = ["ZooEntry", "entries", "fetch", "find_entry", "read_verified", "resolve_alias", "victim_aliases", "zoo_dirs"]
