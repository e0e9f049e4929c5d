"""IMAP's Algorithm 1: collect → bonus → two-stream advantages → PPO update → temperature.

One :class:`Trainer` serves every method (``sa-rl`` = no intrinsic stream) and every
threat model (anything implementing :class:`~imap_rl.envs.threats.ThreatEnv`). A run lives in
a run directory (:mod:`imap_rl.rundir`) with its config, metrics, checkpoints, the final
adversary and its evaluation; an interrupted run resumes from its last checkpoint.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ..envs.threats import ThreatEnv
from .adversary import Adversary
from .bonuses import CollectedStep, Normalisers, make_bonus
from .config import AttackConfig
from .critics import Critics
from .ppo import (
    GaussianPolicy,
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
from .rollout import STEP_ARRAYS, Rollout
from .schedules import Schedule

#: Columns of metrics.csv, one row per update. loss_v_ex / loss_v_in: 0.5·mean((V(s) - R)²) of each
#: stream's critic on the batch before its fit (the fit overlaps the next collection); t_*: the
#: update's wall time in collection, bonus and PPO update; rss_mb: peak memory of the trainer's process.
METRIC_FIELDS = (
    "update",
    "step",
    "time_s",
    "fps",
    "asr",
    "victim_return",
    "victim_return_recent",
    "episode_length",
    "episodes",
    "r_ex",
    "r_in",
    "tau",
    "lambda",
    "loss_pi",
    "loss_v_ex",
    "loss_v_in",
    "loss_mimic",
    "entropy",
    "approx_kl",
    "clipfrac",
    "ev_ex",
    "ev_in",
    "t_collect",
    "t_bonus",
    "t_learn",
    "rss_mb",
)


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
        self.critics = Critics(
            threat.obs_dim, p.hidden, p.lr, p.max_grad_norm, process=cfg.critic_process, threads=cfg.torch_threads
        )
        self.opt_actor = make_adam(self.actor, p.lr)
        self.obs_rms = RunningMeanStd((threat.obs_dim,))
        self.victim_rms = RunningMeanStd((threat.victim_obs_dim,))
        self.ret_ex = ReturnNormalizer(threat.num_envs, p.gamma)
        self.ret_in = ReturnNormalizer(threat.num_envs, p.gamma)
        self.is_game = threat.task_kind == "game"
        self.success_task = threat.task_kind != "dense"  # episodes end in success or failure
        self.bonus = make_bonus(
            cfg.method,
            threat.obs_dim,
            threat.victim_obs_dim,
            threat.act_dim,
            cfg.bonus,
            multi_agent=self.is_game,
            hidden=p.hidden,
            lr=p.lr,
            max_grad_norm=p.max_grad_norm,
        )
        self.br_success = cfg.br_objective == "success" or (cfg.br_objective == "auto" and self.success_task)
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

    def collect(self) -> Rollout:
        """One batch of T = steps_per_update / n transitions from every environment."""
        threat, T, n = self.threat, self.cfg.steps_per_update // self.threat.num_envs, self.threat.num_envs
        if self._obs is None:
            self._obs = threat.reset(seed=1_000_000 + 1000 * self.cfg.seed + 100 * self.update_idx)
            self._victim_obs = None  # the victim's view of s_t: its episode's first state after a reset
        buf: dict[str, list[np.ndarray]] = {k: [] for k in STEP_ARRAYS}
        episodes = []
        self.bonus.start_batch(T * n, self.update_idx, self._norms())
        for _ in range(T):
            self.obs_rms.update(self._obs)
            x = torch.from_numpy(self._normalize(self.obs_rms, self._obs))
            with torch.no_grad():
                mean, log_std = self.actor(x)
                a = mean + log_std.exp() * torch.randn(mean.shape, generator=self.gen)
                logp = log_prob(mean, log_std, a)
            out = threat.step(a.clamp(-1.0, 1.0).numpy())
            # the victim's view of s_t: its previous next state, or its episode's first one where s_t began it
            victim_now = (
                out.victim_start_obs
                if self._victim_obs is None
                else np.where(self._victim_fresh[:, None], out.victim_start_obs, self._victim_obs)
            )
            for k, v in (
                ("obs", x.numpy()),
                ("act", a.numpy()),
                ("logp", logp.numpy()),
                ("r", out.reward),
                ("term", out.terminated),
                ("trunc", out.truncated),
                ("next", out.next_obs),
                ("vnext", out.victim_next_obs),
                ("vstart", out.victim_start_obs),
                ("vnow", victim_now),
            ):
                buf[k].append(v)
            self.bonus.observe(CollectedStep(x.numpy(), victim_now, out.next_obs, out.victim_next_obs))
            episodes += out.episodes
            self._obs = out.obs
            self._victim_obs, self._victim_fresh = out.victim_next_obs, out.terminated | out.truncated
        batch = Rollout(**{k: np.stack(v) for k, v in buf.items()}, episodes=episodes)
        self.victim_rms.update(batch.vnext.reshape(T * n, -1))
        return batch

    # ------------------------------------------------------------- advantages
    def _norms(self) -> Normalisers:
        return Normalisers(self.obs_rms, self.victim_rms, self.cfg.ppo.obs_clip)

    def intrinsic_rewards(self, batch: Rollout) -> np.ndarray:
        """r_in of every transition of the batch, shape (T, n)."""
        return self.bonus.rewards(batch, self._norms(), self.actor).reshape(batch.r.shape)

    # ----------------------------------------------------------------- update
    def learn(self, batch: Rollout, r_in: np.ndarray) -> dict[str, float]:
        p, (T, n) = self.cfg.ppo, batch.r.shape
        N = T * n
        done = batch.term | batch.trunc
        term = batch.term.astype(np.float32)
        names = ("ex", "in") if self.bonus.active else ("ex",)
        obs_flat = batch.obs.reshape(N, -1)
        values = self.critics.values([obs_flat, self._normalize(self.obs_rms, batch.next).reshape(N, -1)], names)
        streams = {}
        for name, rewards, norm in (("ex", batch.r, self.ret_ex), ("in", r_in, self.ret_in)):
            if name not in names:
                continue
            v, v_next = (x.reshape(T, n) for x in values[name])
            adv, ret = gae(norm(rewards, done), v, v_next, term, done, p.gamma, p.gae_lambda)
            streams[name] = (adv.reshape(-1), ret.reshape(-1), v.reshape(-1))
        # every epoch's minibatch order, drawn up front: the critics fit on the same minibatches,
        # possibly in their own process, while the policy's epochs and the next collection run
        # here; nothing waits for that fit until the next batch's values (imap_rl.algo.critics)
        perms = torch.stack([torch.randperm(N, generator=self.gen) for _ in range(p.epochs)])
        self.critics.fit(obs_flat, {k: v[1].astype(np.float32) for k, v in streams.items()}, perms.numpy(), p.minibatch)
        obs = torch.from_numpy(obs_flat)
        act = torch.from_numpy(batch.act.reshape(N, -1))
        old_logp = torch.from_numpy(batch.logp.reshape(-1))
        self.bonus.before_update(obs, self.actor)
        tau = self.schedule.tau if self.bonus.active else 0.0
        adv_total = mix_advantages(
            streams["ex"][0],
            streams["in"][0] if "in" in streams else None,
            tau,
            self.ret_ex.scale,
            self.ret_in.scale,
            self.cfg.advantage_units,
        )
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
                bonus_loss = self.bonus.after_minibatch(idx)  # D: the mimic's fit
                if bonus_loss is not None:
                    stats["loss_mimic"].append(bonus_loss)
                with torch.no_grad():
                    log_ratio = new_logp - old_logp[idx]
                    stats["approx_kl"].append(float(((log_ratio.exp() - 1) - log_ratio).mean()))
                stats["loss_pi"].append(loss_pi.item())
                stats["clipfrac"].append(clipfrac.item())
                stats["entropy"].append(ent.item())
        out = {k: float(np.mean(v)) if v else float("nan") for k, v in stats.items()}
        for name in ("ex", "in"):  # the critic's loss on this batch before its fit (the fit is not waited for)
            out[f"loss_v_{name}"] = (
                float(0.5 * np.mean((streams[name][2] - streams[name][1]) ** 2)) if name in streams else float("nan")
            )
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
        eps = batch.episodes
        nan = float("nan")
        asr = float(np.mean([bool(e.adversary_won) for e in eps])) if eps and self.success_task else nan
        # J_k of BR (docs/design.md). In a success task (a game, a sparse task) J_k is the adversary's success
        # rate over the batch's finished episodes (the previous J_k when none ended), its target
        # min(1.2·J_{k-1}, 1), so that λ grows with the successes and the bonus fades as the adversary starts
        # to succeed. (In a game the mean ±1 outcome per step moves ~70× less than a win rate,
        # 2·episodes/steps per batch: η = 10 would act like η ≈ 0.14.)
        if self.br_success:
            j_br = asr if eps else (self.schedule.prev_j or 0.0)
        else:
            j_br = float(batch.r.mean())
        # the r_ex column: J_k; for games the mean outcome per finished episode (+1 win, -1 loss, 0 draw)
        if self.is_game:
            j = float(np.mean([e.adversary_return for e in eps])) if eps else nan
        else:
            j = j_br
        self.schedule.update(self.step / self.cfg.steps, j_br)  # τ of this update, from this batch
        tau_used = self.schedule.tau if self.bonus.active else 0.0
        stats = self.learn(batch, r_in)
        t3 = time.perf_counter()
        n_steps = batch.r.size
        self.step += n_steps
        self.update_idx += 1
        self.elapsed += t3 - t0
        self.recent_returns.extend(e.victim_return for e in eps)
        return {
            "update": self.update_idx,
            "step": self.step,
            "time_s": self.elapsed,
            "fps": n_steps / (t3 - t0),
            "asr": asr,
            "victim_return": float(np.mean([e.victim_return for e in eps])) if eps else nan,
            "victim_return_recent": float(np.mean(self.recent_returns)) if self.recent_returns else nan,
            "episode_length": float(np.mean([e.length for e in eps])) if eps else nan,
            "episodes": len(eps),
            "r_ex": j,
            "r_in": float(r_in.mean()),
            "tau": tau_used,
            "lambda": self.schedule.lam,
            **stats,
            "t_collect": t1 - t0,
            "t_bonus": t2 - t1,
            "t_learn": t3 - t2,
            "rss_mb": peak_rss_mb(),
        }

    def close(self) -> None:
        """Stop the critics' worker process (the trainer stays readable: checkpoints, adversary)."""
        self.critics.close()

    def adversary(self) -> Adversary:
        meta = {
            "obs_dim": self.threat.obs_dim,
            "act_dim": self.threat.act_dim,
            "hidden": list(self.cfg.ppo.hidden),
            "step": self.step,
            "config": self.cfg.to_dict(),
        }
        return Adversary(self.actor, self.obs_rms, self.cfg.ppo.obs_clip, meta)

    # ------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict[str, Any]:
        return {
            "update": self.update_idx,
            "step": self.step,
            "elapsed": self.elapsed,
            "recent_returns": list(self.recent_returns),
            "actor": self.actor.state_dict(),
            "opt_actor": self.opt_actor.state_dict(),
            **self.critics.state_dict(),
            "obs_rms": self.obs_rms.state_dict(),
            "victim_rms": self.victim_rms.state_dict(),
            "ret_ex": self.ret_ex.state_dict(),
            "ret_in": self.ret_in.state_dict(),
            "bonus": self.bonus.state_dict(),
            "schedule": self.schedule.state_dict(),
            "torch_rng": self.gen.get_state(),
            "rollout": self._rollout_state(),
        }

    def _rollout_state(self) -> dict[str, Any] | None:
        """Where the environments stand between two updates (None before the first collection, or for a
        threat whose state cannot be read): a resume from it continues the same episodes bit for bit."""
        get = getattr(self.threat, "get_state", None)
        if get is None or self._obs is None:
            return None
        threat = get()
        if threat is None:
            return None
        return {
            "obs": self._obs.copy(),
            "victim_obs": None if self._victim_obs is None else self._victim_obs.copy(),
            "victim_fresh": self._victim_fresh.copy(),
            "threat": threat,
        }

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.update_idx, self.step, self.elapsed = int(d["update"]), int(d["step"]), float(d["elapsed"])
        self.recent_returns.extend(d["recent_returns"])
        for name in ("actor", "opt_actor", "obs_rms", "victim_rms", "ret_ex", "ret_in", "bonus", "schedule"):
            getattr(self, name).load_state_dict(d[name])
        self.critics.load_state_dict(d)
        self.gen.set_state(d["torch_rng"])
        rollout = d.get("rollout")
        if rollout is not None and hasattr(self.threat, "set_state"):
            self.threat.set_state(rollout["threat"])
            self._obs = np.array(rollout["obs"])
            self._victim_obs = None if rollout["victim_obs"] is None else np.array(rollout["victim_obs"])
            self._victim_fresh = np.array(rollout["victim_fresh"])
        else:  # older checkpoints, or a threat whose state cannot be read: the environments restart
            self._obs = None


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB; worker processes not included)."""
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


ProgressFn = Callable[[dict[str, float]], None]
