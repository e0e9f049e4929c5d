"""The public victim zoo: a sha256-pinned manifest, local lookup, verification and download."""

from .fetch import fetch
from .manifest import (
    ZooEntry,
    attacker_aliases,
    entries,
    find_entry,
    read_verified,
    resolve_alias,
    victim_aliases,
    zoo_dirs,
)

__all__ = [
    "ZooEntry",
    "attacker_aliases",
    "entries",
    "fetch",
    "find_entry",
    "read_verified",
    "resolve_alias",
    "victim_aliases",
    "zoo_dirs",
]
