"""PPO with one extrinsic and one intrinsic advantage stream (docs/imap-as-implemented.md).

``A = A_ex + τ·A_in`` with both advantages in raw reward units (as the authors' code mixes
them): each stream has its own critic (fitted to returns divided by the stream's return
std), its own return normaliser and its own GAE; ``A`` is normalised per minibatch and
drives one clipped surrogate. The pieces are pure functions (``gae``, ``policy_loss``,
``gaussian_kl``) plus small modules; :meth:`imap_rl.algo.trainer.Trainer.learn` puts them together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn


@dataclass
class PPOConfig:
    """PPO hyperparameters (reference defaults, docs/design.md)."""

    gamma: float = 0.99
    """Discount of both streams."""
    gae_lambda: float = 0.95
    """GAE λ of both streams."""
    clip: float = 0.2
    """Clipping range of the surrogate objective."""
    lr: float = 3e-4
    """Adam learning rate (actor, both critics, mimic)."""
    max_grad_norm: float = 0.5
    """Gradient-norm clip per network."""
    epochs: int = 10
    """Passes over each batch."""
    minibatch: int = 2048
    """Minibatch size."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layers of every network (tanh)."""
    ent_coef: float = 0.0
    """Entropy bonus coefficient."""
    log_std_init: float = 0.0
    """Initial state-independent log standard deviation."""
    obs_clip: float = 10.0
    """Clip of the adversary's normalised observations."""

    def validate(self) -> None:
        from ..errors import ImapError, check_range

        check_range("--gamma", self.gamma, 0, 1, low_open=True)
        check_range("--gae-lambda", self.gae_lambda, 0, 1)
        check_range("--clip", self.clip, 0, low_open=True)
        check_range("--lr", self.lr, 0, 1, low_open=True)
        check_range("--max-grad-norm", self.max_grad_norm, 0, low_open=True)
        check_range("--epochs", self.epochs, 1, integer=True)
        check_range("--minibatch", self.minibatch, 1, integer=True)
        check_range("--ent-coef", self.ent_coef, 0)
        check_range("--log-std-init", self.log_std_init, -20, 5)
        check_range("--obs-clip", self.obs_clip, 0, low_open=True)
        if (
            not isinstance(self.hidden, (tuple, list))
            or not self.hidden
            or any(not isinstance(h, int) or isinstance(h, bool) or h < 1 for h in self.hidden)
        ):
            raise ImapError(f"hidden layers must be positive integers, got {self.hidden}")


def mlp(sizes: list[int], last_gain: float) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        lin = nn.Linear(a, b)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(lin.weight, gain=last_gain if last else math.sqrt(2))
        nn.init.zeros_(lin.bias)
        layers += [lin] if last else [lin, nn.Tanh()]
    return nn.Sequential(*layers)


class GaussianPolicy(nn.Module):
    """Tanh MLP mean with a state-independent log std (orthogonal init, last layer ×0.01)."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], log_std_init: float = 0.0):
        super().__init__()
        self.mean = mlp([obs_dim, *hidden, act_dim], last_gain=0.01)
        self.log_std = nn.Parameter(torch.full((act_dim,), float(log_std_init)))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.mean(x), self.log_std.expand(x.shape[0], -1)


def critic(obs_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    return mlp([obs_dim, *hidden, 1], last_gain=1.0)


def log_prob(mean: torch.Tensor, log_std: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    return (-0.5 * ((a - mean) / log_std.exp()) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def entropy(log_std: torch.Tensor) -> torch.Tensor:
    return (log_std + 0.5 * math.log(2 * math.pi * math.e)).sum(-1)


def gaussian_kl(mu_p: torch.Tensor, ls_p: torch.Tensor, mu_q: torch.Tensor, ls_q: torch.Tensor) -> torch.Tensor:
    """KL(p || q) of diagonal Gaussians, summed over action dimensions."""
    var_p, var_q = (2 * ls_p).exp(), (2 * ls_q).exp()
    return (ls_q - ls_p + (var_p + (mu_p - mu_q) ** 2) / (2 * var_q) - 0.5).sum(-1)


class RunningMeanStd:
    """Running mean/variance (parallel Welford), float64."""

    def __init__(self, shape: tuple[int, ...] = ()):
        self.mean = np.zeros(shape)
        self.var = np.ones(shape)
        self.count = 1e-4

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape(-1, *self.mean.shape)
        b_mean, b_var, b = x.mean(0), x.var(0), x.shape[0]
        delta, tot = b_mean - self.mean, self.count + b
        self.mean = self.mean + delta * b / tot
        self.var = (self.var * self.count + b_var * b + delta**2 * self.count * b / tot) / tot
        self.count = tot

    def normalize(self, x: np.ndarray, clip: float) -> np.ndarray:
        return np.clip((x - self.mean) / np.sqrt(self.var + 1e-8), -clip, clip).astype(np.float32)

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {
            "mean": torch.from_numpy(np.array(self.mean, np.float64)),
            "var": torch.from_numpy(np.array(self.var, np.float64)),
            "count": torch.tensor(self.count, dtype=torch.float64),
        }

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        self.mean, self.var, self.count = d["mean"].numpy().copy(), d["var"].numpy().copy(), float(d["count"])


class ReturnNormalizer:
    """Scales a reward stream by the std of its running discounted return (per stream)."""

    def __init__(self, n_envs: int, gamma: float):
        self.gamma = gamma
        self.ret = np.zeros(n_envs)
        self.rms = RunningMeanStd()

    def __call__(self, rewards: np.ndarray, dones: np.ndarray) -> np.ndarray:
        """``rewards``, ``dones``: (T, n). Updates the statistics and returns scaled rewards."""
        rets = np.empty_like(rewards, dtype=np.float64)
        for t in range(rewards.shape[0]):
            self.ret = self.ret * self.gamma + rewards[t]
            rets[t] = self.ret
            self.ret = np.where(dones[t], 0.0, self.ret)
        self.rms.update(rets.reshape(-1))
        return (rewards / self.scale).astype(np.float32)

    @property
    def scale(self) -> float:
        """The std that divides this stream's rewards (after the last update)."""
        return float(np.sqrt(self.rms.var + 1e-8))

    def state_dict(self) -> dict[str, torch.Tensor]:
        return {"ret": torch.from_numpy(self.ret.copy()), **{f"rms.{k}": v for k, v in self.rms.state_dict().items()}}

    def load_state_dict(self, d: dict[str, torch.Tensor]) -> None:
        self.ret = d["ret"].numpy().copy()
        self.rms.load_state_dict({k[4:]: v for k, v in d.items() if k.startswith("rms.")})


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    next_values: np.ndarray,
    terminated: np.ndarray,
    done: np.ndarray,
    gamma: float,
    lam: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Generalised advantage estimation over a (T, n) batch.

    ``next_values[t]`` is V(s_{t+1}) of the *true* next state (the final observation on a
    time-limit truncation); ``terminated`` stops bootstrapping, ``done`` (terminated or
    truncated) stops the λ-recursion across episode boundaries. Returns (advantages, returns).
    """
    T = rewards.shape[0]
    adv = np.zeros_like(rewards, dtype=np.float32)
    last = np.zeros(rewards.shape[1], np.float32)
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * next_values[t] * (1.0 - terminated[t]) - values[t]
        last = delta + gamma * lam * (1.0 - done[t]) * last
        adv[t] = last
    return adv, adv + values


def mix_advantages(
    adv_ex: np.ndarray, adv_in: np.ndarray | None, tau: float, scale_ex: float, scale_in: float, units: str = "raw"
) -> np.ndarray:
    """``A_ex + τ·A_in`` of two streams whose GAE ran on rewards divided by their return stds.

    ``raw`` (the authors' rule): both advantages back in reward units, ``σ_ex·A_ex + τ·σ_in·A_in``,
    returned divided by ``σ_ex`` — the same after the per-minibatch normalisation, and SA-RL's
    advantages stay bit for bit what they were. ``per-stream``: ``A_ex + τ·A_in`` as they are.
    """
    if adv_in is None:
        return adv_ex
    weight = tau * (scale_in / scale_ex if units == "raw" else 1.0)
    return adv_ex + weight * adv_in


def policy_loss(
    new_logp: torch.Tensor, old_logp: torch.Tensor, adv: torch.Tensor, clip: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """Clipped surrogate loss (to minimise) and the clipped fraction."""
    ratio = (new_logp - old_logp).exp()
    loss = -torch.min(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
    return loss, ((ratio - 1).abs() > clip).float().mean()


def make_adam(module: nn.Module, lr: float) -> torch.optim.Adam:
    return torch.optim.Adam(module.parameters(), lr=lr, eps=1e-5)


def explained_variance(pred: np.ndarray, target: np.ndarray) -> float:
    var = np.var(target)
    return float("nan") if var == 0 else float(1 - np.var(target - pred) / var)
