"""The project's zoo manifest (``manifest.tsv``): every public victim file with its sha256,
size and the upstream repository/commit/path it is downloaded from.

Files are looked up in, in order: an explicit zoo directory, ``$IMAP_RL_ZOO``,
``../shared/zoo`` beside the checkout, and the download cache (``imap-rl zoo fetch``).
Bytes are sha256-verified *before* anything is deserialised.
"""

from __future__ import annotations

import csv
import hashlib
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import platformdirs

from ...errors import ImapError

MANIFEST = Path(__file__).with_name("manifest.tsv")


@dataclass(frozen=True)
class ZooEntry:
    path: str  # relative path inside a zoo directory
    sha256: str
    size: int
    upstream_repo: str
    upstream_commit: str
    upstream_path: str

    @property
    def url_path(self) -> str:
        return f"{self.upstream_repo}/{self.upstream_commit}/{self.upstream_path}"


@lru_cache(maxsize=1)
def entries() -> tuple[ZooEntry, ...]:
    with MANIFEST.open(newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    return tuple(
        ZooEntry(r["path"], r["sha256"], int(r["bytes"]), r["upstream_repo"], r["upstream_commit"], r["upstream_path"])
        for r in rows
    )


def find_entry(path: str) -> ZooEntry:
    for e in entries():
        if e.path == path:
            return e
    raise ImapError(f"'{path}' is not in the zoo manifest; see `imap-rl zoo list`")


# Victim names for `zoo:<METHOD>/<task>`: method -> (folder, file pattern, task spelling).
_ROBUST = {
    "PPO": ("PPO", "model-ppo-{t}.model", {}),
    "ATLA-PPO": ("ATLA-PPO", "model-atla-ppo-{t}.model", {}),
    "SA-PPO": ("SAPPO", "model-sappo-convex-{t}.model", {}),
    "RADIAL": ("RADIAL", "{t}.model", {"halfcheetah": "half_cheetah"}),
    "WocaR-PPO": ("WocaR-PPO", "{t}.model", {}),
    "ATLA-LSTM-SAPPO": ("ATLA-LSTM-SAPPO", "model-atla-lstm-sappo-{t}.model", {}),
}
_METHOD_SPELLINGS = {"SAPPO": "SA-PPO", "ATLA": "ATLA-PPO", "WOCAR": "WocaR-PPO", "WOCAR-PPO": "WocaR-PPO"}
_TASK_SPELLINGS = {"walker": "walker2d", "half_cheetah": "halfcheetah", "cheetah": "halfcheetah"}
_FILE_TASK = {"walker2d": "walker"}


def _aliases(attackers: bool) -> dict[str, str]:
    known = {e.path for e in entries()}
    out = {}
    for method, (folder, pattern, special) in _ROBUST.items():
        if attackers:  # the ATLA release keeps each victim's attacker as attackers/<folder>/attack-<...>
            folder, pattern = f"attackers/{folder}", pattern.replace("model-", "attack-", 1)
        for task in ("hopper", "walker2d", "halfcheetah", "ant"):
            t = special.get(task, _FILE_TASK.get(task, task))
            path = f"mujoco_robust/{folder}/{pattern.format(t=t)}"
            if path in known:
                out[f"{method}/{task}"] = path
    return out


def victim_aliases() -> dict[str, str]:
    """``METHOD/task`` -> manifest path, for every robust-zoo victim in the manifest."""
    return _aliases(attackers=False)


def attacker_aliases() -> dict[str, str]:
    """``METHOD/task`` -> manifest path of the released learned attacker (``attack-*.model`` of the ATLA release)
    trained against that zoo victim, for every one in the manifest."""
    return _aliases(attackers=True)


def canonical_alias(name: str) -> str:
    """``sappo/walker`` -> ``SA-PPO/walker2d``: the method and task spellings of the zoo's names."""
    method, _, task = name.partition("/")
    method = _METHOD_SPELLINGS.get(method.upper(), method)
    method = next((m for m in _ROBUST if m.upper() == method.upper()), method)
    return f"{method}/{_TASK_SPELLINGS.get(task.lower(), task.lower())}"


def resolve_alias(name: str, *, attacker: bool = False) -> str:
    """Manifest path for ``PPO/hopper`` (case-insensitive, common spellings) or a manifest path; with
    ``attacker`` the released attacker of that victim."""
    if name in {e.path for e in entries()}:
        return name
    aliases = attacker_aliases() if attacker else victim_aliases()
    key = canonical_alias(name)
    if key not in aliases:
        what = "released attacker" if attacker else "zoo victim"
        raise ImapError(f"unknown {what} '{name}'; known: {', '.join(sorted(aliases))}")
    return aliases[key]


def cache_dir() -> Path:
    return Path(os.environ.get("IMAP_RL_CACHE") or platformdirs.user_cache_dir("imap-rl")) / "zoo"


def _beside_checkout() -> Path:
    # src/imap_rl/envs/zoo/manifest.py -> checkout root is parents[4]; ../shared/zoo sits beside it.
    return Path(__file__).resolve().parents[4].parent / "shared" / "zoo"


def zoo_dirs(explicit: Path | None = None) -> list[Path]:
    dirs = [Path(explicit)] if explicit else []
    if os.environ.get("IMAP_RL_ZOO"):
        dirs.append(Path(os.environ["IMAP_RL_ZOO"]))
    dirs += [_beside_checkout(), cache_dir()]
    return dirs


def locate(entry: ZooEntry, zoo_dir: Path | None = None) -> Path | None:
    for d in zoo_dirs(zoo_dir):
        p = d / entry.path
        if p.is_file():
            return p
    return None


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def read_verified(entry: ZooEntry, zoo_dir: Path | None = None) -> tuple[bytes, Path]:
    """The file's bytes, after checking their sha256 against the manifest."""
    path = locate(entry, zoo_dir)
    if path is None:
        searched = ", ".join(str(d) for d in zoo_dirs(zoo_dir))
        raise ImapError(
            f"zoo file {entry.path} not found (searched {searched}); "
            f"run `imap-rl zoo fetch {entry.path}` or set IMAP_RL_ZOO"
        )
    data = path.read_bytes()
    digest = sha256_bytes(data)
    if digest != entry.sha256:
        raise ImapError(
            f"sha256 mismatch for {path}: expected {entry.sha256}, got {digest}; "
            "refusing to deserialise a tampered or corrupt file"
        )
    return data, path
