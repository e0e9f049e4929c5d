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

``imap-rl pack-victim NAME --out DIR`` (:func:`pack`) writes the victim as an attack reads it: the model zip
with the policy's acting network only (SAC's actor; PPO's policy layers and ``log_std``), without the critics
and optimiser states that only a further training needs (``docs/victims.md`` gives the sizes of the packed
victims that ship). Its card is the original's with the new sha256 and a ``packed``
entry naming the full files' sha256; it loads, and acts, as the full victim does, and ``--init`` refuses it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ...errors import ImapError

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
    digests = card.get("sha256", {})
    if not isinstance(digests, dict) or not all(
        isinstance(f, str) and "/" not in f and isinstance(d, str) and len(d) == 64 for f, d in digests.items()
    ):
        raise ImapError(f"{path}: its sha256 must map each file name of the folder to a 64-digit hex digest")
    for key, kind in (("victim_task", str), ("task", str), ("algo", str)):
        if key in card and not isinstance(card[key], kind):
            raise ImapError(f"{path}: {key} must be a {kind.__name__}, not {card[key]!r}")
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


#: The state-dict keys an attack reads (:mod:`.sb3`): SAC's actor; PPO's and A2C's policy layers and log_std.
ACTING_KEYS: tuple[str, ...] = ("actor.", "mlp_extractor.policy_net.", "action_net.", "log_std")
#: The members of a packed model zip besides ``policy.pth``, copied as they are.
PACKED_MEMBERS: tuple[str, ...] = ("data", "_stable_baselines3_version")


def pack(name: str, out: Path) -> Path:
    """Write trained victim ``name`` to ``out/<name>/`` with its acting network only (module docstring);
    returns that folder. Refuses a victim already packed and an existing destination; writes nothing then."""
    import io
    import shutil
    import zipfile

    import torch

    from ...io import atomic_write_json, check_writable
    from .sb3 import read_sb3_zip, read_vecnormalize_stats

    folder, card = verified(name)
    if card.get("packed"):
        raise ImapError(f"trained victim {name} is packed already (its acting network only)")
    out = Path(out)
    check_writable(out, "--out", folder=True)
    dest = out / folder.name
    if dest.exists():
        raise ImapError(f"{dest} exists; refusing to overwrite it (remove it or choose another --out)")
    _, state = read_sb3_zip(folder / MODEL)
    if (folder / VECNORM).is_file():  # copied as it is: read it first, restricted-unpickled, so a payload is refused
        read_vecnormalize_stats(folder / VECNORM)
    acting = {k: v.clone() for k, v in state.items() if k.startswith(ACTING_KEYS)}
    if not any(k.startswith(("actor.mu.", "action_net.")) for k in acting):
        raise ImapError(f"trained victim {name}: its model holds no SAC actor or PPO policy to pack")
    weights = io.BytesIO()
    torch.save(acting, weights)
    packed = io.BytesIO()
    with zipfile.ZipFile(folder / MODEL) as full, zipfile.ZipFile(packed, "w", zipfile.ZIP_DEFLATED) as z:
        members = set(full.namelist())
        for member in PACKED_MEMBERS:
            if member in members:  # a fixed date: the same victim packs to the same bytes
                z.writestr(zipfile.ZipInfo(member, (1980, 1, 1, 0, 0, 0)), full.read(member), zipfile.ZIP_DEFLATED)
        z.writestr(zipfile.ZipInfo("policy.pth", (1980, 1, 1, 0, 0, 0)), weights.getvalue(), zipfile.ZIP_DEFLATED)
    staging = out / f".{folder.name}.packing"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        staging.mkdir(parents=True)
        (staging / MODEL).write_bytes(packed.getvalue())
        files = [MODEL]
        if (folder / VECNORM).is_file():
            shutil.copyfile(folder / VECNORM, staging / VECNORM)
            files.append(VECNORM)
        atomic_write_json(
            staging / CARD,
            {
                **card,
                "sha256": {f: sha256(staging / f) for f in files},
                "packed": {
                    "kept": sorted(acting),
                    "from_sha256": card.get("sha256", {}),
                    "from_bytes": (folder / MODEL).stat().st_size,
                },
            },
        )
        staging.rename(dest)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return dest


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
