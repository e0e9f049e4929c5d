"""Victims trained here (``imap-rl train-victim``), kept in a registry folder and found by name.

A trained victim is a folder ``<registry>/<name>/`` with

* ``model.zip`` — the Stable-Baselines3 model as ``model.save`` wrote it;
* ``vecnormalize.pkl`` — its observation normaliser (VecNormalize statistics);
* ``card.json`` — what it is: task, algorithm, steps, seed, the command that made it, its measured
  no-attack score (success over 200 episodes on success tasks, else the return), library versions,
  training wall time, and the sha256 of both files.

``--victim trained:NAME`` loads ``<registry>/NAME`` (or ``trained:PATH`` a folder anywhere): the card
is read first, the task checked against the one it was trained for, the files' sha256 verified,
then the model read with the pickle-free SB3 loader (:mod:`.sb3`).

The registry is ``$IMAP_RL_VICTIMS``, else ``~/.local/share/imap-rl/victims``; the victims that ship
with the package live in ``imap_rl/victims/data/trained`` and are found after it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..errors import ImapError

CARD = "card.json"
MODEL = "model.zip"
VECNORM = "vecnormalize.pkl"
CARD_FORMAT = "imap-rl/victim-card"
PACKAGED = Path(__file__).parent / "data" / "trained"


def registry_dir() -> Path:
    """Where ``train-victim`` registers victims: ``$IMAP_RL_VICTIMS`` or ``~/.local/share/imap-rl/victims``."""
    env = os.environ.get("IMAP_RL_VICTIMS")
    return Path(env) if env else Path.home() / ".local" / "share" / "imap-rl" / "victims"


def sha256(path: Path) -> str:
    from ..zoo.manifest import sha256_bytes

    return sha256_bytes(Path(path).read_bytes())


def locate(name: str) -> Path:
    """The folder of trained victim ``name`` (a registered name, or a path to a folder with a card)."""
    if "/" in name or name.startswith("."):
        folder = Path(name)
        if not (folder / CARD).is_file():
            raise ImapError(f"trained victim folder {folder} holds no {CARD}")
        return folder
    for root in (registry_dir(), PACKAGED):
        if (root / name / CARD).is_file():
            return root / name
    known = sorted({p.parent.name for root in (registry_dir(), PACKAGED) for p in root.glob(f"*/{CARD}")})
    raise ImapError(
        f"no trained victim named '{name}' in {registry_dir()} (known: {', '.join(known) or 'none'}; "
        "train one with imap-rl train-victim)"
    )


def read_card(folder: Path) -> dict[str, Any]:
    path = Path(folder) / CARD
    try:
        card = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ImapError(f"{path} is unreadable: {exc}") from None
    if not isinstance(card, dict) or card.get("format") != CARD_FORMAT:
        raise ImapError(f"{path} is not an imap-rl victim card")
    return card


def load_trained(name: str, task: Any) -> Any:
    """The SB3 victim of trained victim ``name``, after checking its card against ``task`` and its files' sha256."""
    from .sb3 import load_sb3

    folder, card = verified(name, task)
    victim = load_sb3(folder / MODEL, folder / VECNORM if (folder / VECNORM).is_file() else None)
    victim.description = f"trained:{name} ({card.get('algo')}, {card.get('steps')} steps, seed {card.get('seed')})"
    return victim


def verified(name: str, task: Any = None) -> tuple[Path, dict[str, Any]]:
    """The folder and card of trained victim ``name``, once the card fits ``task`` (None: any) and every file
    matches the sha256 on it."""
    folder = locate(name)
    card = read_card(folder)
    if task is not None:
        trained_for, wanted = card.get("victim_task"), getattr(task, "victims_of", task.name)
        if trained_for != wanted:
            also = "" if wanted == task.name else f" (whose victims are {wanted}'s)"
            raise ImapError(f"trained victim {name} was trained for {trained_for}, not for {task.name}{also}")
    for file, digest in card.get("sha256", {}).items():
        path = folder / file
        if not path.is_file():
            raise ImapError(f"trained victim {name}: {path} is missing")
        if sha256(path) != digest:
            raise ImapError(f"trained victim {name}: {path} does not match the sha256 on its card; refused")
    return folder, card


def trained_files(name: str) -> dict[str, str]:
    """The files of trained victim ``name`` with their sha256 (a run records them)."""
    folder = locate(name)
    return {str(folder / f): sha256(folder / f) for f in (CARD, MODEL, VECNORM) if (folder / f).is_file()}


def registered() -> dict[str, str]:
    """Every trained victim found here (registry first, then the packaged ones): name → the task it serves."""
    out: dict[str, str] = {}
    for root in (registry_dir(), PACKAGED):
        for card_path in sorted(root.glob(f"*/{CARD}")):
            name = card_path.parent.name
            if name in out:
                continue
            try:
                out[name] = str(read_card(card_path.parent).get("victim_task"))
            except ImapError:
                continue  # an unreadable card is reported when that victim is used
    return out
