"""Victim evaluation: N seeded episodes on a batch of environments, with or without an attack.

Episode ``i`` starts from ``env.reset(seed=seed + i)`` whatever the number of parallel
environments, and the random attack of episode ``i`` draws from its own generator, so
an episode's initial state and noise stream do not depend on ``envs``. (Batched float32
inference of a different batch size can still differ in the last bit, which chaotic
locomotion can amplify; same config ⇒ same numbers.)
"""
from __future__ import annotations

import platform
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Literal

import numpy as np

from . import __version__
from .errors import ImapError
from .tasks import Task, get_task
from .threats import Norm, SingleAgentThreat, random_direction
from .victims import Victim, load_victim

Attack = Literal["none", "random"]
ATTACKS: tuple[str, ...] = ("none", "random")


@dataclass
class EvaluateConfig:
    """Settings of ``imap-rl evaluate`` (the CLI's defaults come from here)."""

    task: str = "hopper"
    """Task name: hopper, walker2d, halfcheetah or ant."""
    victim: str = "builtin:hopper"
    """Victim spec, e.g. builtin:hopper, zoo:PPO/hopper, sb3:model.zip+vecnormalize.pkl."""
    attacks: tuple[str, ...] = ATTACKS
    """Which attacks to evaluate: none (clean) and/or random (uniform noise in the ε-ball)."""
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

    def validate(self) -> None:
        if self.episodes < 1:
            raise ImapError(f"--episodes must be ≥ 1, got {self.episodes}")
        if self.envs < 1:
            raise ImapError(f"--envs must be ≥ 1, got {self.envs}")
        if self.eps is not None and not self.eps > 0:
            raise ImapError(f"--eps must be > 0, got {self.eps}")
        if self.norm not in ("linf", "l2"):
            raise ImapError(f"--norm must be linf or l2, got {self.norm!r}")
        bad = [a for a in self.attacks if a not in ATTACKS]
        if bad or not self.attacks:
            raise ImapError(f"unknown attack {bad[0] if bad else '(none given)'}; choose from {', '.join(ATTACKS)}")


@dataclass
class EpisodeStats:
    attack: str
    returns: list[float]
    lengths: list[int]
    successes: list[bool] | None = None
    seconds: float = 0.0
    summary: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        r = np.asarray(self.returns, np.float64)
        self.summary = {"mean": float(r.mean()), "std": float(r.std()), "min": float(r.min()),
                        "max": float(r.max()), "mean_length": float(np.mean(self.lengths)), "episodes": len(r)}
        if self.successes is not None:
            self.summary["success_rate"] = float(np.mean(self.successes))


#: An attack during evaluation: (raw observations (n, d), per-env generators) -> adversary outputs in [-1, 1].
AttackFn = Callable[[np.ndarray, list[np.random.Generator]], np.ndarray]


def run_episodes(threat: SingleAgentThreat, *, episodes: int, seed: int, attack: AttackFn | None = None,
                 deterministic: bool = True, progress: Callable[[int], None] | None = None) -> tuple[list[float], list[int]]:
    """Run ``episodes`` victim episodes over the threat's environments; episode i is reset with ``seed + i``.

    ``attack=None`` is the clean victim (a zero perturbation).
    """
    pool, victim = threat.envs, threat.victim
    n = min(len(pool), episodes)
    returns = np.zeros(episodes)
    lengths = np.zeros(episodes, np.int64)
    slot_episode = np.full(n, -1)
    obs = np.zeros((n, threat.obs_dim))
    rngs: list[np.random.Generator] = [np.random.default_rng() for _ in range(n)]
    act_rng = np.random.default_rng(seed)
    next_episode = 0

    def start(slot: int) -> None:
        nonlocal next_episode
        if next_episode >= episodes:
            slot_episode[slot] = -1
            return
        slot_episode[slot] = next_episode
        obs[slot], _ = pool[slot].reset(seed=seed + next_episode)
        rngs[slot] = np.random.default_rng([seed, next_episode])
        next_episode += 1

    for j in range(n):
        start(j)
    victim.reset(np.ones(n, bool))
    while (slot_episode >= 0).any():
        a = attack(obs, rngs) if attack is not None else np.zeros((n, threat.act_dim), np.float32)
        actions = threat.victim_actions(obs, a, deterministic=deterministic, rng=act_rng)
        started = np.zeros(n, bool)
        for j in np.flatnonzero(slot_episode >= 0):
            ep = slot_episode[j]
            obs[j], r, terminated, truncated, _ = pool[j].step(actions[j])
            returns[ep] += r
            lengths[ep] += 1
            if terminated or truncated:
                if progress:
                    progress(1)
                start(j)
                started[j] = True
        if started.any():
            victim.reset(started)
    return returns.tolist(), lengths.tolist()


def random_attack(norm: Norm) -> AttackFn:
    """Uniform samples from the unit ball every step (scaled by ε inside the threat)."""

    def fn(obs: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        return np.stack([random_direction(g, (obs.shape[1],), norm) for g in rngs[:len(obs)]]).astype(np.float32)

    return fn


def versions() -> dict[str, str]:
    import gymnasium
    import mujoco
    import torch

    return {"imap_rl": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__, "torch": torch.__version__}


def evaluate(cfg: EvaluateConfig, progress: Callable[[str, int], Callable[[int], None]] | None = None) -> dict[str, Any]:
    """Evaluate ``cfg.victim`` on ``cfg.task`` under each of ``cfg.attacks``; returns a JSON-ready dict."""
    cfg.validate()
    task = get_task(cfg.task)
    victim = load_victim(cfg.victim, task)
    eps = task.eps if cfg.eps is None else cfg.eps
    threat = SingleAgentThreat(task, victim, min(cfg.envs, cfg.episodes), eps=eps, norm=cfg.norm)
    results = {}
    try:
        for attack in cfg.attacks:
            fn = random_attack(cfg.norm) if attack == "random" else None
            t0 = time.perf_counter()
            returns, lengths = run_episodes(threat, episodes=cfg.episodes, seed=cfg.seed, attack=fn,
                                            deterministic=cfg.deterministic,
                                            progress=progress(attack, cfg.episodes) if progress else None)
            results[attack] = EpisodeStats(attack, returns, lengths, seconds=time.perf_counter() - t0)
    finally:
        threat.close()
    return {
        "format": "imap-rl/evaluation", "version": 1,
        "config": {**asdict(cfg), "eps": eps, "attacks": list(cfg.attacks)},
        "victim": victim.description,
        "results": {k: {**asdict(v)} for k, v in results.items()},
        "versions": versions(),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def evaluate_adversary(cfg: Any, adversary: Any, *, episodes: int | None = None, envs: int | None = None,
                       seed: int = 0, progress: Callable[[str, int], Callable[[int], None]] | None = None) -> dict[str, Any]:
    """The victim of attack config ``cfg`` with no attack, random noise and ``adversary`` (all deterministic)."""
    from .trainer import build_threat

    episodes = cfg.eval_episodes if episodes is None else episodes
    threat = build_threat(cfg, min(envs or cfg.eval_envs, max(episodes, 1)))
    attacks: dict[str, AttackFn | None] = {"none": None, "random": random_attack(cfg.norm),
                                            "adversary": lambda obs, rngs: adversary.act(obs)}
    results = {}
    try:
        for name, fn in attacks.items():
            if episodes == 0:
                break
            t0 = time.perf_counter()
            returns, lengths = run_episodes(threat, episodes=episodes, seed=seed, attack=fn,
                                            progress=progress(name, episodes) if progress else None)
            results[name] = asdict(EpisodeStats(name, returns, lengths, seconds=time.perf_counter() - t0))
    finally:
        threat.close()
    return {"format": "imap-rl/evaluation", "version": 1, "config": cfg.to_dict(),
            "eps": threat.eps, "victim": threat.victim.description, "adversary_step": adversary.meta.get("step"),
            "results": results, "versions": versions(), "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}

