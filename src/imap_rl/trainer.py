"""IMAP's Algorithm 1: collect → bonus → two-stream advantages → PPO update → temperature.

One :class:`Trainer` serves every method (``sa-rl`` = no intrinsic stream) and every
threat model (anything implementing :class:`~imap_rl.threats.ThreatEnv`). A run lives in
a run directory (:mod:`imap_rl.rundir`) with its config, metrics, checkpoints, the final
adversary and its evaluation; an interrupted run resumes from its last checkpoint.
"""
from __future__ import annotations

import copy
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np
import torch

from .adversary import Adversary
from .bonuses import METHODS, SCORED_STATES, BonusBatch, BonusConfig, IntrinsicBonus
from .bonuses.knn import LISTS as PC_LISTS
from .critics import Critics
from .errors import ImapError, check_field_types, check_range
from .evaluate import SIM_BACKENDS, make_threat
from .ppo import (
    GaussianPolicy,
    PPOConfig,
    ReturnNormalizer,
    RunningMeanStd,
    entropy,
    explained_variance,
    gae,
    log_prob,
    make_adam,
    mix_advantages,
    policy_loss,
)
from .schedules import SCHEDULES, Schedule
from .tasks import Task, resolve_task
from .threats import THREATS, SlotThreat, ThreatEnv
from .victims import Victim

#: How a run records a task or victim that was given as a Python object (not resumable by name).
OBJECT = "object:"


@dataclass
class AttackConfig:
    """Everything that defines an attack run (the CLI's defaults come from here)."""

    task: str | Task = "hopper"
    """Task: hopper, walker2d, halfcheetah, ant; games: you-shall-not-pass, kick-and-defend (library
    calls: also a :class:`~imap_rl.tasks.Task`, e.g. ``Task.from_env`` over a Gymnasium env factory)."""
    victim: str | Victim | None = None
    """Victim spec (see `imap-rl evaluate --help`); default: the task's (hopper: builtin:hopper); library
    calls: also a :class:`~imap_rl.victims.Victim` object."""
    method: str = "pc"
    """sa-rl (no bonus; ap-marl in games) or an IMAP regulariser: sc, pc, r, d."""
    schedule: str = "const"
    """Temperature schedule of the intrinsic stream: const, linear, exp, br."""
    advantage_units: str = "raw"
    """How the two streams' advantages are put on one scale before ``A_ex + τ·A_in``: ``raw`` (the
    authors' code: both in raw reward units, so the intrinsic reward's size sets its weight) or
    ``per-stream`` (each stream divided by its own return std first, so τ = 1 weighs the streams
    equally whatever their sizes; this project's rule before docs/imap-as-implemented.md)."""
    threat: str = "observation"
    """observation (perturb the victim's input) or action (perturb its output). Games have one
    threat, the opponent (the adversary plays the other agent): threat, eps, norm, white_box and
    sim_backend keep their defaults there."""
    eps: float | None = None
    """Perturbation radius (default: the task's ε)."""
    norm: str = "linf"
    """Perturbation ball: linf or l2."""
    white_box: bool = False
    """Use the negated victim reward as the adversary's reward (NOT black-box; for comparison only)."""
    steps: int = 500_000
    """Adversary environment steps (the paper uses 5M)."""
    envs: int = 64
    """Parallel environments."""
    steps_per_update: int = 8192
    """Transitions collected per PPO update (a multiple of envs)."""
    seed: int = 0
    """Seed of networks, sampling and environment resets."""
    eta: float = 10.0
    """BR step size η."""
    br_objective: str = "auto"
    """J_k that BR asks to improve by 20 % per update (SPEC "Temperature schedules"): ``success``, the
    adversary's success rate over the episodes that ended in the batch, with the target capped at 1
    (success tasks; a game's adversary succeeds when it wins); ``per-step``, the adversary's mean
    extrinsic reward per step of the batch; ``auto``: success in games, per-step elsewhere."""
    eval_episodes: int = 100
    """Deterministic episodes of the final evaluation."""
    eval_envs: int = 16
    """Environments of the final evaluation."""
    checkpoint_every: int = 5
    """Updates between resumable checkpoints."""
    snapshot_every: int = 25
    """Updates between kept adversary snapshots (0: none)."""
    torch_threads: int = 1
    """Torch intra-op threads (1 is fastest for 64x64 networks on CPU)."""
    workers: int = 1
    """Processes that step the environments and the victim during training (2 uses both cores)."""
    sim_threads: int = 2
    """Threads running MuJoCo's steps inside each process (single-agent tasks and games; results
    unchanged; on this 2-core machine 2 threads gave −1 … +17 % steps/s on Hopper/Ant and 1.8× on
    the games' collection, docs/performance.md and docs/results.md)."""
    sim_backend: str = "direct"
    """Simulation of the single-agent tasks: direct (our vectorised stepping of the same MuJoCo
    models, identical dynamics and results, faster) or gymnasium (each environment's env.step)."""
    critic_process: bool = True
    """Fit the two critics in a second process while the policy's PPO epochs run (same results;
    the update's larger part moves to the second core, docs/performance.md)."""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    bonus: BonusConfig = field(default_factory=BonusConfig)

    @property
    def updates(self) -> int:
        return self.steps // self.steps_per_update

    @property
    def task_name(self) -> str:
        return self.task if isinstance(self.task, str) else f"{OBJECT}{self.task.name}"

    @property
    def victim_name(self) -> str | None:
        return self.victim if self.victim is None or isinstance(self.victim, str) else \
            f"{OBJECT}{getattr(self.victim, 'description', type(self.victim).__name__)}"

    def validate(self) -> None:
        if not isinstance(self.task, (str, Task)):
            raise ImapError(f"task must be a task name or a Task, got {self.task!r}")
        if self.victim is not None and not isinstance(self.victim, str) and not hasattr(self.victim, "act"):
            raise ImapError(f"victim must be a victim spec or a Victim object, got {self.victim!r}")
        check_field_types(self, skip=("task",))
        for what, name in (("task", self.task_name), ("victim", self.victim_name)):
            if name is not None and name.startswith(OBJECT):
                if isinstance(getattr(self, what), str):
                    raise ImapError(f"this run's {what} was a Python object given to imap_rl.attack() ({name[len(OBJECT):]}); "
                                    f"resume it from Python: attack(resume=RUN_DIR, {what}=<the same object>)")
                if self.workers != 1:
                    raise ImapError(f"--workers must be 1 when the {what} is a Python object (it is not sent to "
                                    "worker processes)")
        task = resolve_task(self.task)
        methods = ("ap-marl", *(m for m in METHODS if m != "sa-rl")) if task.is_game else METHODS  # games: ap-marl is the bonus-free baseline
        if self.method not in methods:
            raise ImapError(f"unknown method '{self.method}' for {self.task}; choose from {', '.join(methods)}")
        if task.is_game:
            given = [flag for flag, set_ in (("--threat", self.threat != "observation"), ("--eps", self.eps is not None),
                                             ("--norm", self.norm != "linf"), ("--white-box", self.white_box),
                                             ("--sim-backend", self.sim_backend != "direct")) if set_]
            if given:
                raise ImapError(f"{given[0]} does not apply to {self.task}: in a game the adversary plays the "
                                "opponent; there is no perturbation of the victim")
        if self.schedule not in SCHEDULES:
            raise ImapError(f"unknown schedule '{self.schedule}'; choose from {', '.join(SCHEDULES)}")
        if self.br_objective not in BR_OBJECTIVES:
            raise ImapError(f"unknown --br-objective '{self.br_objective}'; choose from {', '.join(BR_OBJECTIVES)}")
        if self.br_objective == "success" and not task.is_game:
            raise ImapError(f"--br-objective success needs episodes that succeed or fail; {self.task} has a dense "
                            "reward (use per-step or auto)")
        if self.advantage_units not in ADVANTAGE_UNITS:
            raise ImapError(f"unknown --advantage-units '{self.advantage_units}'; choose from {', '.join(ADVANTAGE_UNITS)}")
        if self.threat not in THREATS:
            raise ImapError(f"unknown threat '{self.threat}'; choose from {', '.join(THREATS)}")
        if self.norm not in ("linf", "l2"):
            raise ImapError(f"--norm must be linf or l2, got {self.norm!r}")
        if self.eps is not None:  # beyond the victim's observation clip (action threat: the whole range) nothing changes
            check_range("--eps", self.eps, 0, EPS_MAX[self.threat] if self.threat in EPS_MAX else None, low_open=True)
        check_range("--steps", self.steps, 1, integer=True)
        check_range("--envs", self.envs, 1, integer=True)
        check_range("--steps-per-update", self.steps_per_update, 1, integer=True)
        check_range("--seed", self.seed, 0, integer=True)
        check_range("--eta", self.eta, 0)
        check_range("--eval-envs", self.eval_envs, 1, integer=True)
        if not isinstance(self.ppo, PPOConfig) or not isinstance(self.bonus, BonusConfig):
            raise ImapError("ppo and bonus must be a PPOConfig and a BonusConfig")
        self.ppo.validate()
        self.bonus.validate()
        if self.steps_per_update % self.envs:
            raise ImapError(f"--steps-per-update ({self.steps_per_update}) must be a positive multiple of --envs ({self.envs})")
        if self.steps < self.steps_per_update:
            raise ImapError(f"--steps ({self.steps}) is less than one update ({self.steps_per_update} steps)")
        if self.ppo.minibatch < 1 or self.ppo.minibatch > self.steps_per_update:
            raise ImapError(f"--minibatch must be in [1, {self.steps_per_update}], got {self.ppo.minibatch}")
        if self.method == "pc" and self.bonus.pc_capacity < self.steps_per_update:
            raise ImapError(f"--pc-capacity ({self.bonus.pc_capacity}) must hold at least one batch ({self.steps_per_update})")
        if self.bonus.scored_state not in SCORED_STATES:
            raise ImapError(f"unknown --scored-state '{self.bonus.scored_state}'; choose from {', '.join(SCORED_STATES)}")
        if self.bonus.pc_lists not in PC_LISTS:
            raise ImapError(f"unknown --pc-lists '{self.bonus.pc_lists}'; choose from {', '.join(PC_LISTS)}")
        if not 0 <= self.bonus.xi <= 1:
            raise ImapError(f"--xi must be in [0, 1], got {self.bonus.xi}")
        if self.sim_backend not in SIM_BACKENDS:
            raise ImapError(f"unknown --sim-backend '{self.sim_backend}'; choose from {', '.join(SIM_BACKENDS)}")
        if self.sim_threads < 1:
            raise ImapError(f"--sim-threads must be ≥ 1, got {self.sim_threads}")
        if not 1 <= self.workers <= self.envs:
            raise ImapError(f"--workers must be in [1, --envs], got {self.workers}")
        if self.checkpoint_every < 1 or self.snapshot_every < 0:
            raise ImapError("--checkpoint-every must be ≥ 1 and --snapshot-every ≥ 0")
        if self.eval_episodes < 0:
            raise ImapError(f"--eval-episodes must be ≥ 0, got {self.eval_episodes}")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; a task or victim given as a Python object is recorded by name, ``object:<name>``."""
        plain = replace(self, task=self.task_name, victim=self.victim_name)
        return asdict(plain)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AttackConfig:
        d = dict(d)
        # runs recorded before the field existed mixed per-stream-normalised advantages
        d.setdefault("advantage_units", "per-stream")
        ppo = PPOConfig(**{**d.pop("ppo", {}), "hidden": tuple(d.get("ppo", {}).get("hidden", PPOConfig.hidden))})
        bonus = BonusConfig(**{"scored_state": "next", **d.pop("bonus", {})})  # older runs scored s_{t+1}
        return cls(**d, ppo=ppo, bonus=bonus)


BR_OBJECTIVES: tuple[str, ...] = ("auto", "success", "per-step")
"""Choices of ``AttackConfig.br_objective``."""
#: Largest ε per threat: the victim's normalised observations are clipped to ±10 (the zoo's clip),
#: and an action perturbation of 2 half-ranges already reaches every action.
EPS_MAX = {"observation": 10.0, "action": 2.0}
ADVANTAGE_UNITS: tuple[str, ...] = ("raw", "per-stream")
"""Choices of ``AttackConfig.advantage_units``."""


#: Columns of metrics.csv, one row per update. loss_v_ex / loss_v_in: 0.5·mean((V(s) - R)²) of each
#: stream's critic on the batch before its fit (the fit overlaps the next collection); t_*: the
#: update's wall time in collection, bonus and PPO update; rss_mb: peak memory of the trainer's process.
METRIC_FIELDS = ("update", "step", "time_s", "fps", "asr", "victim_return", "victim_return_recent", "episode_length",
                 "episodes", "r_ex", "r_in", "tau", "lambda", "loss_pi", "loss_v_ex", "loss_v_in", "loss_mimic",
                 "entropy", "approx_kl", "clipfrac", "ev_ex", "ev_in", "t_collect", "t_bonus", "t_learn", "rss_mb")


def build_threat(cfg: AttackConfig, n_envs: int) -> SlotThreat:
    return make_threat(cfg.task, cfg.victim, n_envs, threat=cfg.threat, eps=cfg.eps, norm=cfg.norm,  # type: ignore[arg-type]
                       white_box=cfg.white_box, sim_threads=cfg.sim_threads, sim_backend=cfg.sim_backend)


def build_training_threat(cfg: AttackConfig) -> ThreatEnv:
    """The training environments: in this process, or split over ``cfg.workers`` processes."""
    if cfg.workers == 1:
        return build_threat(cfg, cfg.envs)
    import functools

    from .threats.parallel import ParallelThreat

    build_threat(cfg, 1).close()  # fail here, with a clear error, before any worker starts
    factory = functools.partial(make_threat, cfg.task, cfg.victim, threat=cfg.threat, eps=cfg.eps, norm=cfg.norm,
                                white_box=cfg.white_box, sim_threads=cfg.sim_threads, sim_backend=cfg.sim_backend)
    return ParallelThreat(factory, cfg.envs, cfg.workers)


class Trainer:
    """The adversary's learner. ``state_dict``/``load_state_dict`` make it resumable."""

    def __init__(self, cfg: AttackConfig, threat: ThreatEnv):
        cfg.validate()
        self.cfg, self.threat = cfg, threat
        torch.set_num_threads(cfg.torch_threads)
        torch.manual_seed(cfg.seed)
        p = cfg.ppo
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.actor = GaussianPolicy(threat.obs_dim, threat.act_dim, p.hidden, p.log_std_init)
        self.critics = Critics(threat.obs_dim, p.hidden, p.lr, p.max_grad_norm, process=cfg.critic_process,
                               threads=cfg.torch_threads)
        self.opt_actor = make_adam(self.actor, p.lr)
        self.obs_rms = RunningMeanStd((threat.obs_dim,))
        self.victim_rms = RunningMeanStd((threat.victim_obs_dim,))
        self.ret_ex = ReturnNormalizer(threat.num_envs, p.gamma)
        self.ret_in = ReturnNormalizer(threat.num_envs, p.gamma)
        self.is_game = bool(getattr(threat, "is_game", False))
        self.bonus = IntrinsicBonus(cfg.method, threat.obs_dim, threat.victim_obs_dim, threat.act_dim, cfg.bonus,
                                    multi_agent=self.is_game, hidden=p.hidden, lr=p.lr, max_grad_norm=p.max_grad_norm)
        self.br_success = cfg.br_objective == "success" or (cfg.br_objective == "auto" and self.is_game)
        self.schedule = Schedule(cfg.schedule, eta=cfg.eta, success_task=self.br_success)
        self.update_idx = 0
        self.step = 0
        self.elapsed = 0.0
        self.recent_returns: deque[float] = deque(maxlen=100)
        self._obs: np.ndarray | None = None
        self._victim_obs: np.ndarray | None = None  # the victim's view of the next s_t (None: after a reset)
        self._victim_fresh = np.zeros(threat.num_envs, bool)  # where that s_t starts a new episode

    # ---------------------------------------------------------------- rollout
    def _normalize(self, rms: RunningMeanStd, x: np.ndarray) -> np.ndarray:
        return rms.normalize(x, self.cfg.ppo.obs_clip)

    def collect(self) -> dict[str, Any]:
        """One batch of T = steps_per_update / n transitions from every environment."""
        threat, T, n = self.threat, self.cfg.steps_per_update // self.threat.num_envs, self.threat.num_envs
        if self._obs is None:
            self._obs = threat.reset(seed=1_000_000 + 1000 * self.cfg.seed + 100 * self.update_idx)
            self._victim_obs = None  # the victim's view of s_t: its episode's first state after a reset
        current = self.cfg.bonus.scored_state == "current"  # SC/PC score s_t (else s_{t+1})
        buf: dict[str, list[np.ndarray]] = {k: [] for k in ("obs", "act", "logp", "r", "term", "trunc", "next",
                                                            "vnext", "vstart", "vnow")}
        episodes = []
        # PC points of a batch are normalised with the statistics as they stood when its collection
        # began (the first batch: as they stand at its end), so that the background kNN worker can
        # search them while the simulation runs (bonuses/coverage.py)
        pc_rms = None
        if self.bonus.method == "pc" and self.update_idx > 0:  # RunningMeanStd.update rebinds: frozen copies
            pc_rms = (copy.copy(self.obs_rms), copy.copy(self.victim_rms))
        stream = pc_rms is not None and self.bonus.streams
        if stream:
            self.bonus.begin(T * n)
        for _ in range(T):
            self.obs_rms.update(self._obs)
            x = torch.from_numpy(self._normalize(self.obs_rms, self._obs))
            with torch.no_grad():
                mean, log_std = self.actor(x)
                a = mean + log_std.exp() * torch.randn(mean.shape, generator=self.gen)
                logp = log_prob(mean, log_std, a)
            out = threat.step(a.clamp(-1.0, 1.0).numpy())
            # the victim's view of s_t: its previous next state, or its episode's first one where s_t began it
            victim_now = out.victim_start_obs if self._victim_obs is None else \
                np.where(self._victim_fresh[:, None], out.victim_start_obs, self._victim_obs)
            for k, v in (("obs", x.numpy()), ("act", a.numpy()), ("logp", logp.numpy()), ("r", out.reward),
                         ("term", out.terminated), ("trunc", out.truncated), ("next", out.next_obs),
                         ("vnext", out.victim_next_obs), ("vstart", out.victim_start_obs), ("vnow", victim_now)):
                buf[k].append(v)
            if stream:
                states, victim_states = (x.numpy(), victim_now) if current else (
                    self._normalize(pc_rms[0], out.next_obs), out.victim_next_obs)
                self.bonus.feed(states, self._normalize(pc_rms[1], victim_states) if self.bonus.feeds_victim else None)
            episodes += out.episodes
            self._obs = out.obs
            self._victim_obs, self._victim_fresh = out.victim_next_obs, out.terminated | out.truncated
        batch = {k: np.stack(v) for k, v in buf.items()}  # (T, n, ...)
        self.victim_rms.update(batch["vnext"].reshape(T * n, -1))
        batch["episodes"] = episodes
        batch["pc_rms"], batch["streamed"] = pc_rms, stream
        return batch

    # ------------------------------------------------------------- advantages
    def intrinsic_rewards(self, batch: dict[str, Any]) -> np.ndarray:
        T, n = batch["r"].shape
        if not self.bonus.active:
            return np.zeros((T, n))
        flat = lambda a: a.reshape(T * n, -1)
        obs = torch.from_numpy(flat(batch["obs"]))
        mean = log_std = None
        if self.bonus.divergence is not None:  # only D reads the behaviour policy
            with torch.no_grad():
                mean, log_std = self.actor(obs)
        obs_rms, victim_rms = batch.get("pc_rms") or (self.obs_rms, self.victim_rms)
        if batch.get("streamed"):  # PC has the states already (fed while collecting)
            states = victim_states = victim_next = None
        else:
            victim_next = self._normalize(victim_rms, flat(batch["vnext"]))
            if self.cfg.bonus.scored_state == "current":  # s_t as the policy saw it (normalised when collected)
                states, victim_states = flat(batch["obs"]), self._normalize(victim_rms, flat(batch["vnow"]))
            else:
                states, victim_states = self._normalize(obs_rms, flat(batch["next"])), victim_next
        b = BonusBatch(obs=obs, states=states, victim_states=victim_states, victim_next=victim_next,
                       victim_start=self._normalize(self.victim_rms, flat(batch["vstart"])), mean=mean, log_std=log_std)
        return self.bonus(b).reshape(T, n)

    # ----------------------------------------------------------------- update
    def learn(self, batch: dict[str, Any], r_in: np.ndarray) -> dict[str, float]:
        p, (T, n) = self.cfg.ppo, batch["r"].shape
        N = T * n
        done = batch["term"] | batch["trunc"]
        term = batch["term"].astype(np.float32)
        names = ("ex", "in") if self.bonus.active else ("ex",)
        obs_flat = batch["obs"].reshape(N, -1)
        values = self.critics.values([obs_flat, self._normalize(self.obs_rms, batch["next"]).reshape(N, -1)], names)
        streams = {}
        for name, rewards, norm in (("ex", batch["r"], self.ret_ex), ("in", r_in, self.ret_in)):
            if name not in names:
                continue
            v, v_next = (x.reshape(T, n) for x in values[name])
            adv, ret = gae(norm(rewards, done), v, v_next, term, done, p.gamma, p.gae_lambda)
            streams[name] = (adv.reshape(-1), ret.reshape(-1), v.reshape(-1))
        # every epoch's minibatch order, drawn up front: the critics fit on the same minibatches,
        # possibly in their own process, while the policy's epochs and the next collection run
        # here; nothing waits for that fit until the next batch's values (imap_rl.critics)
        perms = torch.stack([torch.randperm(N, generator=self.gen) for _ in range(p.epochs)])
        self.critics.fit(obs_flat, {k: v[1].astype(np.float32) for k, v in streams.items()}, perms.numpy(), p.minibatch)
        obs = torch.from_numpy(obs_flat)
        act = torch.from_numpy(batch["act"].reshape(N, -1))
        old_logp = torch.from_numpy(batch["logp"].reshape(-1))
        if self.bonus.divergence is not None:
            with torch.no_grad():  # π_behaviour for the mimic; cloned: log_std is a view of a parameter Adam updates
                old_mean, old_log_std = (t.clone() for t in self.actor(obs))
        tau = self.schedule.tau if self.bonus.active else 0.0
        adv_total = mix_advantages(streams["ex"][0], streams["in"][0] if "in" in streams else None, tau,
                                   self.ret_ex.scale, self.ret_in.scale, self.cfg.advantage_units)
        adv_t = torch.from_numpy(adv_total.astype(np.float32))
        stats: dict[str, list[float]] = {k: [] for k in ("loss_pi", "loss_mimic", "approx_kl", "clipfrac", "entropy")}
        for perm in perms:
            for idx in perm.split(p.minibatch):
                mean, log_std = self.actor(obs[idx])
                new_logp = log_prob(mean, log_std, act[idx])
                a = adv_t[idx]
                a = (a - a.mean()) / (a.std() + 1e-8)
                loss_pi, clipfrac = policy_loss(new_logp, old_logp[idx], a, p.clip)
                ent = entropy(log_std).mean()
                self.opt_actor.zero_grad()
                (loss_pi - p.ent_coef * ent).backward()
                torch.nn.utils.clip_grad_norm_(self.actor.parameters(), p.max_grad_norm)
                self.opt_actor.step()
                if self.bonus.divergence is not None:
                    stats["loss_mimic"].append(self.bonus.divergence.update(obs[idx], old_mean[idx], old_log_std[idx]))
                with torch.no_grad():
                    log_ratio = new_logp - old_logp[idx]
                    stats["approx_kl"].append(float(((log_ratio.exp() - 1) - log_ratio).mean()))
                stats["loss_pi"].append(loss_pi.item())
                stats["clipfrac"].append(clipfrac.item())
                stats["entropy"].append(ent.item())
        out = {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}
        for name in ("ex", "in"):  # the critic's loss on this batch before its fit (the fit is not waited for)
            out[f"loss_v_{name}"] = (float(0.5 * np.mean((streams[name][2] - streams[name][1]) ** 2))
                                     if name in streams else float("nan"))
        out["ev_ex"] = explained_variance(streams["ex"][2], streams["ex"][1])
        out["ev_in"] = explained_variance(streams["in"][2], streams["in"][1]) if "in" in streams else float("nan")
        return out

    # ------------------------------------------------------------------- loop
    def train_update(self) -> dict[str, float]:
        """One iteration of Algorithm 1; returns the metrics row."""
        t0 = time.perf_counter()
        batch = self.collect()
        t1 = time.perf_counter()
        r_in = self.intrinsic_rewards(batch)
        t2 = time.perf_counter()
        eps = batch["episodes"]
        nan = float("nan")
        asr = float(np.mean([bool(e.adversary_won) for e in eps])) if eps and self.is_game else nan
        # J_k of BR (SPEC). A game is a success task: J_k is the adversary's win rate over the batch's
        # finished episodes (the previous J_k when none ended), its target min(1.2·J_{k-1}, 1), so that
        # λ grows with the wins and the bonus fades as the adversary starts to win. (The mean ±1 outcome
        # per step moves ~70× less than a win rate, 2·episodes/steps per batch: η = 10 would act like
        # η ≈ 0.14.)
        if self.br_success:
            j_br = asr if eps else (self.schedule.prev_j or 0.0)
        else:
            j_br = float(batch["r"].mean())
        # the r_ex column: J_k; for games the mean outcome per finished episode (+1 win, -1 loss, 0 draw)
        if self.is_game:
            j = float(np.mean([e.adversary_return for e in eps])) if eps else nan
        else:
            j = j_br
        self.schedule.update(self.step / self.cfg.steps, j_br)  # τ of this update, from this batch
        tau_used = self.schedule.tau if self.bonus.active else 0.0
        stats = self.learn(batch, r_in)
        t3 = time.perf_counter()
        n_steps = batch["r"].size
        self.step += n_steps
        self.update_idx += 1
        self.elapsed += t3 - t0
        self.recent_returns.extend(e.victim_return for e in eps)
        return {"update": self.update_idx, "step": self.step, "time_s": self.elapsed, "fps": n_steps / (t3 - t0),
                "asr": asr,
                "victim_return": float(np.mean([e.victim_return for e in eps])) if eps else nan,
                "victim_return_recent": float(np.mean(self.recent_returns)) if self.recent_returns else nan,
                "episode_length": float(np.mean([e.length for e in eps])) if eps else nan, "episodes": len(eps),
                "r_ex": j, "r_in": float(r_in.mean()), "tau": tau_used, "lambda": self.schedule.lam, **stats,
                "t_collect": t1 - t0, "t_bonus": t2 - t1, "t_learn": t3 - t2, "rss_mb": peak_rss_mb()}

    def close(self) -> None:
        """Stop the critics' worker process (the trainer stays readable: checkpoints, adversary)."""
        self.critics.close()

    def adversary(self) -> Adversary:
        meta = {"obs_dim": self.threat.obs_dim, "act_dim": self.threat.act_dim, "hidden": list(self.cfg.ppo.hidden),
                "step": self.step, "config": self.cfg.to_dict()}
        return Adversary(self.actor, self.obs_rms, self.cfg.ppo.obs_clip, meta)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "update": self.update_idx, "step": self.step, "elapsed": self.elapsed,
            "recent_returns": list(self.recent_returns),
            "actor": self.actor.state_dict(), "opt_actor": self.opt_actor.state_dict(), **self.critics.state_dict(),
            "obs_rms": self.obs_rms.state_dict(), "victim_rms": self.victim_rms.state_dict(),
            "ret_ex": self.ret_ex.state_dict(), "ret_in": self.ret_in.state_dict(),
            "bonus": self.bonus.state_dict(), "schedule": self.schedule.state_dict(),
            "torch_rng": self.gen.get_state(),
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.update_idx, self.step, self.elapsed = int(d["update"]), int(d["step"]), float(d["elapsed"])
        self.recent_returns.extend(d["recent_returns"])
        for name in ("actor", "opt_actor", "obs_rms", "victim_rms", "ret_ex", "ret_in", "bonus", "schedule"):
            getattr(self, name).load_state_dict(d[name])
        self.critics.load_state_dict(d)
        self.gen.set_state(d["torch_rng"])
        self._obs = None  # environments restart (MuJoCo state is not checkpointed)


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB; worker processes not included)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


ProgressFn = Callable[[dict[str, float]], None]
