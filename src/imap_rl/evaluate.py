"""Victim evaluation: N seeded episodes on a batch of environments, with or without an attack.

Episode ``i`` starts from ``reset(seed=seed + i)`` whatever the number of parallel
environments, the random attack of episode ``i`` draws from its own generator, and the
victims' and the adversary's forward passes are computed a row at a time
(:func:`imap_rl.envs.victims.base.rowwise`), so an episode's result does not depend on ``envs``:
the same config gives the same numbers, with any number of environments, on the same machine.

Single-agent tasks report the victim's return; sparse tasks also its success rate (episodes
that reached the goal) and games the attack success rate ASR = adversary wins / episodes,
each with a Wilson 95 % interval.
"""

from __future__ import annotations

import math
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from . import __version__
from .blas import one_blas_thread
from .envs.tasks import GameTask, resolve_task
from .envs.threats import Norm, SlotThreat, make_threat, random_direction
from .errors import MAX_ENVS, MAX_EPISODES, MAX_SEED, MAX_THREADS, ImapError, check_field_types, check_range

ATTACKS: tuple[str, ...] = ("none", "random")
GAME_ATTACKS: tuple[str, ...] = ("none", "random", "zoo")


class Attack(Protocol):
    """Adversary outputs in [-1, 1] for the current adversary observations of all slots."""

    def __call__(self, obs: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray: ...


@dataclass
class EvaluateConfig:
    """Settings of ``imap-rl evaluate`` (the CLI's defaults come from here)."""

    task: str = "hopper"
    """Task, a name of the task registry: {tasks} (imap-rl tasks lists them with their sizes, ε and
    victims)."""
    victim: str | None = None
    """Victim spec, one of the schemes: {victim_specs} (default: the task's)."""
    attacks: tuple[str, ...] = ATTACKS
    """none (clean; games: a do-nothing opponent), random (uniform in the ε-ball / control range), zoo (games: the zoo
    opponent)."""
    episodes: int = 50
    """Episodes per attack."""
    envs: int = 8
    """Environments stepped side by side (victim inference is batched over them)."""
    seed: int = 0
    """Episode i is reset with seed + i."""
    eps: float | None = None
    """Radius of the perturbation ball in the victim's normalised observation space (default: the task's ε)."""
    norm: Norm = "linf"
    """Perturbation ball: linf (default) or l2."""
    deterministic: bool = True
    """Victim acts with its mean action (the evaluation protocol); False samples."""
    sim_threads: int = 2
    """Threads running MuJoCo (the same episodes with any number)."""
    adversary: str | None = None
    """A released learned attacker as the attack named adversary: released:PPO/ant (the ATLA release's attacker
    of zoo:PPO/ant, sha256-verified) or released:FILE (an ATLA attack-*.model)."""

    def validate(self) -> None:
        check_range("--episodes", self.episodes, 1, MAX_EPISODES, integer=True)
        check_range("--envs", self.envs, 1, MAX_ENVS, integer=True)
        check_range("--sim-threads", self.sim_threads, 1, MAX_THREADS, integer=True)
        check_field_types(self)
        if self.victim is not None and not isinstance(self.victim, str):
            raise ImapError(f"victim must be a victim spec, got {self.victim!r}")
        if self.eps is not None:
            check_range("--eps", self.eps, 0, 10.0, low_open=True)
        check_range("--seed", self.seed, 0, MAX_SEED, integer=True)
        if self.norm not in ("linf", "l2"):
            raise ImapError(f"--norm must be linf or l2, got {self.norm!r}")
        game = resolve_task(self.task).is_game
        if game and (self.eps is not None or self.norm != "linf"):
            raise ImapError(
                f"{'--eps' if self.eps is not None else '--norm'} does not apply to {self.task}: in a "
                "game the attacks are opponents (none: do-nothing, random, zoo)"
            )
        if self.adversary is not None:
            from .envs.victims.released import is_released_spec

            if game:
                raise ImapError(
                    f"a released attacker perturbs observations; {self.task} is a game (its attacks are opponents)"
                )
            if not is_released_spec(self.adversary):
                raise ImapError(
                    "adversary must be a released attacker spec (released:PPO/ant or released:FILE), "
                    f"got {self.adversary!r}"
                )
            check_attacks(self.attacks, (*ATTACKS, "adversary"), self.task)
            if "adversary" not in self.attacks:
                raise ImapError("a released adversary is given but the attacks do not name adversary")
            return
        check_attacks(self.attacks, GAME_ATTACKS if game else ATTACKS, self.task)


def check_attacks(names: tuple[str, ...], allowed: tuple[str, ...], where: str) -> None:
    """An ImapError naming the first attack of ``names`` not in ``allowed`` (or none given)."""
    if isinstance(names, str) or not isinstance(names, (tuple, list)):
        raise ImapError(f"the attacks must be a list of names from {', '.join(allowed)}, got {names!r}")
    bad = [a for a in names if a not in allowed]
    if bad or not names:
        raise ImapError(
            f"unknown attack {bad[0] if bad else '(none given)'} for {where}; choose from {', '.join(allowed)}"
        )


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    if n == 0:
        return (float("nan"), float("nan"))
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass
class EpisodeStats:
    attack: str
    returns: list[float]
    lengths: list[int]
    victim_won: list[bool] | None = None
    adversary_won: list[bool] | None = None
    seconds: float = 0.0
    scored_by: str = "return"
    """``return`` (dense tasks), ``success`` (sparse tasks: the victim's success rate), ``asr`` (games)."""
    summary: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        r = np.asarray(self.returns, np.float64)
        self.summary = {
            "mean": float(r.mean()),
            "std": float(r.std()),
            "min": float(r.min()),
            "max": float(r.max()),
            "mean_length": float(np.mean(self.lengths)),
            "episodes": len(r),
        }
        if self.scored_by == "success" and self.victim_won is not None:
            n, k = len(self.victim_won), int(np.sum(self.victim_won))
            self.summary.update(success=k / n, success_ci95=list(wilson_interval(k, n)))
        elif self.adversary_won is not None and self.victim_won is not None:
            n, k = len(self.adversary_won), int(np.sum(self.adversary_won))
            self.summary.update(
                asr=k / n,
                asr_ci95=list(wilson_interval(k, n)),
                victim_win_rate=float(np.mean(self.victim_won)),
                draw_rate=float(np.mean(~np.asarray(self.victim_won) & ~np.asarray(self.adversary_won))),
            )


def run_episodes(
    threat: SlotThreat,
    *,
    episodes: int,
    seed: int,
    attack: Attack | None = None,
    progress: Callable[[int], None] | None = None,
) -> EpisodeStats:
    """Run ``episodes`` victim episodes over the threat's slots; episode i is reset with ``seed + i``.

    ``attack=None`` is the clean victim (a zero perturbation; in games a do-nothing opponent).
    An attack with a ``reset(mask)`` method is told where new episodes start.
    """
    n = min(threat.num_envs, episodes)
    returns, lengths = np.zeros(episodes), np.zeros(episodes, np.int64)
    v_won, a_won = np.zeros(episodes, bool), np.zeros(episodes, bool)
    slot_episode = np.full(threat.num_envs, -1)
    rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(threat.num_envs)]
    next_episode = 0

    def start(j: int) -> bool:
        nonlocal next_episode
        if next_episode >= episodes:
            slot_episode[j] = -1
            return False
        slot_episode[j] = next_episode
        threat.reset_slot(j, seed + next_episode)
        rngs[j] = np.random.default_rng([seed, next_episode])
        next_episode += 1
        return True

    started = np.array([start(j) if j < n else False for j in range(threat.num_envs)])
    t0 = time.perf_counter()
    while (slot_episode >= 0).any():
        threat.begin_episodes(started)
        if hasattr(attack, "reset"):
            attack.reset(started)  # type: ignore[union-attr]
        active = slot_episode >= 0
        a = attack(threat.obs, rngs) if attack is not None else np.zeros((threat.num_envs, threat.act_dim), np.float32)
        out = threat.step_slots(a, active)
        started = np.zeros(threat.num_envs, bool)
        for j in np.flatnonzero(active):
            ep = slot_episode[j]
            returns[ep] += out.victim_reward[j]
            lengths[ep] += 1
            if out.terminated[j] or out.truncated[j]:
                v_won[ep], a_won[ep] = out.victim_won[j], out.adversary_won[j]
                if progress:
                    progress(1)
                started[j] = start(int(j))
    game, outcomes = threat.task_kind == "game", threat.task_kind != "dense"
    return EpisodeStats(
        "",
        returns.tolist(),
        lengths.tolist(),
        v_won.tolist() if outcomes else None,
        a_won.tolist() if outcomes else None,
        seconds=time.perf_counter() - t0,
        scored_by="asr" if game else "success" if outcomes else "return",
    )


def random_attack(norm: Norm, dim: int) -> Attack:
    """Uniform samples from the unit ball every step (scaled by ε, or to the control range, by the threat)."""

    def fn(obs: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        return np.stack([random_direction(g, (dim,), norm) for g in rngs[: len(obs)]]).astype(np.float32)

    return fn


class PolicyAttack:
    """A frozen policy with the Victim interface acting as the opponent (e.g. the zoo blocker)."""

    def __init__(self, policy: Any, scale: float):
        self.policy, self.scale = policy, scale

    def reset(self, mask: np.ndarray) -> None:
        self.policy.reset(mask)

    def __call__(self, obs: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        return self.policy.act(self.policy.normalize(obs)) / self.scale


def versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import torch

    return {
        "imap_rl": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "gymnasium": gymnasium.__version__,
        "mujoco": mujoco.__version__,
        "torch": torch.__version__,
    }


def baseline_attacks(task_name: str, names: tuple[str, ...], norm: Norm, act_dim: int) -> dict[str, Attack | None]:
    out: dict[str, Attack | None] = {}
    for name in names:
        if name == "none":
            out[name] = None
        elif name == "random":
            out[name] = random_attack(norm, act_dim)
        else:  # zoo opponent of a game
            from .envs.games.base import CTRL_LIMIT
            from .envs.victims import load_victim

            task = resolve_task(task_name)
            assert isinstance(task, GameTask)  # the zoo opponent is a game's baseline only
            out[name] = PolicyAttack(load_victim(task.game.zoo_opponent, task), CTRL_LIMIT)
    return out


def _run_all(
    threat: SlotThreat,
    attacks: dict[str, Attack | None],
    episodes: int,
    seed: int,
    progress: Callable[[str, int], Callable[[int], None]] | None,
) -> dict[str, Any]:
    results = {}
    try:
        for name, fn in attacks.items():
            stats = run_episodes(
                threat, episodes=episodes, seed=seed, attack=fn, progress=progress(name, episodes) if progress else None
            )
            stats.attack = name
            results[name] = asdict(stats)
    finally:
        threat.close()
    return results


EpisodeProgress = Callable[[str, int], Callable[[int], None]]


@one_blas_thread
def evaluate(cfg: EvaluateConfig, progress: EpisodeProgress | None = None) -> dict[str, Any]:
    """Evaluate ``cfg.victim`` on ``cfg.task`` under each of ``cfg.attacks``; returns a JSON-ready dict."""
    cfg.validate()
    task = resolve_task(cfg.task)
    released = None
    if cfg.adversary is not None:  # read and checked against the task before any environment is made
        from .envs.victims.released import load_released

        released = load_released(cfg.adversary)
        released.check_fits(cfg.task, task.obs_dim, task.obs_dim)
    threat = make_threat(
        cfg.task,
        cfg.victim,
        min(cfg.envs, cfg.episodes),
        eps=cfg.eps,
        norm=cfg.norm,
        deterministic=cfg.deterministic,
        seed=cfg.seed,
        sim_threads=cfg.sim_threads,
    )
    attacks = baseline_attacks(cfg.task, tuple(a for a in cfg.attacks if a != "adversary"), cfg.norm, threat.act_dim)
    if released is not None:
        attacks["adversary"] = released.attach(threat.victim)
    attacks = {a: attacks[a] for a in cfg.attacks}  # in the order asked
    victim = threat.victim.description
    eps = getattr(threat, "eps", None)
    extra = {} if released is None else {"adversary": released.meta | {"description": released.description}}
    extra["victim_files"] = dict(getattr(threat.victim, "files", {}))
    return {
        "format": "imap-rl/evaluation",
        "version": 1,
        "config": {
            **asdict(cfg),
            "eps": eps,
            "attacks": list(cfg.attacks),
            "victim": cfg.victim or task.default_victim,
        },
        "victim": victim,
        **extra,
        "results": _run_all(threat, attacks, cfg.episodes, cfg.seed, progress),
        "versions": versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


@one_blas_thread
def evaluate_adversary(
    cfg: Any,
    adversary: Any,
    *,
    episodes: int | None = None,
    envs: int | None = None,
    seed: int = 0,
    progress: Callable[[str, int], Callable[[int], None]] | None = None,
    attacks: tuple[str, ...] | None = None,
    victim_files: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The victim of attack config ``cfg`` under the baselines and ``adversary`` (all deterministic).

    ``attacks`` picks among the task's baselines and ``"adversary"`` (default: all of them). ``victim_files``
    (the run's record of the files its victim was read from, path → sha256): the victim loaded now must be read
    from files of the same contents, or nothing runs."""
    episodes = cfg.eval_episodes if episodes is None else episodes
    task = resolve_task(cfg.task)
    allowed = (*(GAME_ATTACKS if task.is_game else ATTACKS), "adversary")
    names = allowed if attacks is None else tuple(attacks)
    check_attacks(names, allowed, f"a {cfg.task} adversary")
    threat = make_threat(
        cfg.task,
        cfg.victim,
        min(envs or cfg.eval_envs, max(episodes, 1)),
        threat=cfg.threat,
        eps=cfg.eps,
        norm=cfg.norm,
        white_box=cfg.white_box,
        sim_threads=cfg.sim_threads,
    )  # the same episodes with any number of threads
    files = dict(getattr(threat.victim, "files", {}))
    if victim_files:
        _check_same_victim(victim_files, files, threat)
    fns = baseline_attacks(cfg.task, tuple(a for a in names if a != "adversary"), cfg.norm, threat.act_dim)
    if "adversary" in names:
        fns["adversary"] = lambda obs, rngs: adversary.act(obs)
    chosen = {a: fns[a] for a in names}  # in the order asked
    eps = getattr(threat, "eps", None)
    victim = threat.victim.description
    if episodes:
        results = _run_all(threat, chosen, episodes, seed, progress)
    else:
        threat.close()
        results = {}
    return {
        "format": "imap-rl/evaluation",
        "version": 1,
        "config": cfg.to_dict(),
        "eps": eps,
        "victim": victim,
        "victim_files": files,
        "adversary_step": adversary.meta.get("step"),
        "results": results,
        "versions": versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def _check_same_victim(recorded: dict[str, str], now: dict[str, str], threat: Any) -> None:
    """An ImapError (the threat closed) unless the victim is read from files with the contents the adversary
    was trained against (compared by sha256: a zoo file found in another folder is the same victim)."""
    if sorted(recorded.values()) == sorted(now.values()):
        return
    threat.close()
    was = ", ".join(f"{p} (sha256 {d[:12]})" for p, d in recorded.items())
    got = ", ".join(f"{p} (sha256 {d[:12]})" for p, d in now.items()) or "no file"
    raise ImapError(
        f"the adversary was trained against {was}; the victim is now read from {got}: refusing to evaluate it "
        "against another victim"
    )
