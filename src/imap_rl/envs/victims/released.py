"""Released learned attackers (the ``attack-*.model`` files of the ATLA release) as an evaluation yardstick.

Each file is an ATLA-format checkpoint (read with the same restricted unpickler as the zoo victims, after its
sha256 is checked against the manifest) whose ``adversary_policy_model`` maps a state to a perturbation of it.
Its authors applied it at test time as: the state normalised by the observation filter, the adversary's
*mean* (no sampling), squashed by ``hardtanh`` and scaled by ε, added in that normalised space; an LSTM
adversary carries its recurrent state through the episode. :class:`ReleasedAdversary` returns
``hardtanh(mean)`` in ``[-1, 1]^d``, and the observation threat adds ``ε·a`` to the victim's normalised input,
which is that rule (the threat clips the result to the victim's ±10 as every attack here; the authors did not
clip after the perturbation, which only matters where a normalised coordinate lies within ε of 10).

The adversary reads the state as the attacked victim's own filter normalises it (:meth:`attach`), as in the
authors' test runs, where the attack network was fed the states of the victim's environment. For every released
attacker but one the filter stored in the attack file is the victim's to the bit; ``PPO/hopper``'s file embeds
the victim it was trained against, which is not ``zoo:PPO/hopper``, and its filter is that victim's (through
the file's own filter that attacker leaves ``zoo:PPO/hopper`` about twice the return: 1043 against 579 over 50
episodes).

A yardstick only: nothing in imap-rl trains from, distils or initialises from these files.

Specs: ``released:PPO/ant`` (a zoo name, sha256-verified: the attacker trained against ``zoo:PPO/ant``),
``released:mujoco_robust/attackers/…`` (a manifest path), or ``released:FILE`` (a local ATLA attack file).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ImapError
from .atla import LstmVictim, load_checkpoint, victim_from_checkpoint
from .base import MlpVictim, Victim

SCHEME = "released"
ATTACKERS_DIR = "mujoco_robust/attackers/"


@dataclass
class ReleasedAdversary:
    """A released ATLA attacker: ``act(obs)`` gives ``hardtanh(mean)`` for raw observations; LSTM state per slot."""

    policy: MlpVictim | LstmVictim
    spec: str
    description: str
    sha256: str
    zoo_victim: str | None = None
    """``zoo:METHOD/task`` the attacker was released against (None for a local file)."""
    task: str | None = None
    """The task its zoo name names (None for a local file)."""
    meta: dict[str, Any] = field(default_factory=dict)
    input_filter: Callable[[np.ndarray], np.ndarray] | None = None
    """The normalisation of the adversary's input: the attacked victim's (:meth:`attach`), else its file's."""

    @property
    def obs_dim(self) -> int:
        return self.policy.obs_dim

    @property
    def act_dim(self) -> int:
        return self.policy.act_dim

    def attach(self, victim: Victim) -> ReleasedAdversary:
        """Read states through ``victim``'s own observation normaliser (the authors' rule)."""
        self.input_filter = victim.normalize
        return self

    def reset(self, started: np.ndarray) -> None:
        """New episodes start in the slots where ``started`` is set: their recurrent state restarts from zero."""
        self.policy.reset(started)

    def __call__(self, obs: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        return self.act(obs)  # deterministic: the generators are not drawn from

    def act(self, obs: np.ndarray) -> np.ndarray:
        normalize = self.input_filter or self.policy.normalize
        mean = self.policy.act(np.asarray(normalize(np.asarray(obs, np.float64)), np.float32), deterministic=True)
        return np.clip(mean, -1.0, 1.0).astype(np.float32)

    def check_fits(self, task_name: str, obs_dim: int, act_dim: int) -> None:
        """An ImapError unless this attacker perturbs ``obs_dim``-dim observations of ``task_name``."""
        if self.task is not None and self.task != task_name:
            raise ImapError(f"released attacker {self.spec} attacks {self.task} victims, not {task_name}")
        if self.obs_dim != obs_dim or self.act_dim != act_dim:
            raise ImapError(
                f"released attacker {self.spec} perturbs {self.obs_dim}-dim observations (outputs {self.act_dim}), "
                f"but task {task_name}'s adversary sees {obs_dim} and perturbs {act_dim}: it is for another task"
            )


def is_released_spec(spec: object) -> bool:
    return isinstance(spec, str) and spec.startswith(f"{SCHEME}:")


def load_released(spec: str, *, zoo_dir: Path | None = None) -> ReleasedAdversary:
    """The attacker of ``released:NAME`` (see module doc); an ImapError for anything that is not one."""
    import hashlib

    from ..zoo import find_entry, read_verified, resolve_alias
    from ..zoo.manifest import entries

    if not is_released_spec(spec):
        raise ImapError(f"a released attacker spec is released:NAME (e.g. released:PPO/ant), got {spec!r}")
    rest = spec.partition(":")[2]
    if not rest:
        raise ImapError(f"{spec}: name a released attacker, e.g. released:PPO/ant (known: {_known()})")
    manifest_paths = {e.path for e in entries()}
    task, zoo_victim = released_target(spec) or (None, None)
    looks_like_name = rest.count("/") == 1 and not rest.startswith((".", "/")) and not rest.endswith(".model")
    if rest in manifest_paths or looks_like_name and not Path(rest).exists():
        if rest in manifest_paths and not rest.startswith(ATTACKERS_DIR):
            raise ImapError(f"{rest} is a zoo victim, not a released attacker (known: {_known()})")
        path = resolve_alias(rest, attacker=True)
        entry = find_entry(path)
        data, _ = read_verified(entry, zoo_dir)  # sha256 checked before deserialisation
        description = f"released:{entry.path} (sha256 {entry.sha256[:12]})"
    else:
        task = zoo_victim = None  # a local file: no zoo name says what it attacks
        p = Path(rest)
        if not p.is_file():
            raise ImapError(f"released attacker file not found: {p} (zoo names: {_known()})")
        data = p.read_bytes()
        description = f"released:{p}"
    ckpt = load_checkpoint(data)
    if "adversary_policy_model" not in ckpt:
        raise ImapError(f"{spec} holds no adversary_policy_model: an ATLA victim checkpoint, not a released attacker")
    policy = victim_from_checkpoint(
        {"policy_model": ckpt["adversary_policy_model"], "envs": ckpt["envs"]}, f"{description} adversary"
    )
    if policy.act_dim != policy.obs_dim:
        raise ImapError(
            f"{spec}: its adversary outputs {policy.act_dim} values for {policy.obs_dim}-dim states; a released "
            "observation attacker outputs one per state coordinate"
        )
    digest = hashlib.sha256(data).hexdigest()
    return ReleasedAdversary(policy, spec, description, digest, zoo_victim, task, {"sha256": digest, "spec": spec})


def released_target(spec: str) -> tuple[str, str] | None:
    """``(task, zoo victim spec)`` that a zoo-named released attacker was released against (None for a file);
    reads no file."""
    from ..zoo.manifest import attacker_aliases, canonical_alias

    rest = spec.partition(":")[2]
    aliases = attacker_aliases()
    name = next((k for k, v in aliases.items() if v == rest), None) or canonical_alias(rest)
    if name not in aliases:
        return None
    return name.partition("/")[2], f"zoo:{name}"


def _known() -> str:
    from ..zoo.manifest import attacker_aliases

    return ", ".join(sorted(attacker_aliases()))
