"""Divergence (D) bonus: a mimic policy chases the adversary; the bonus is how far it lags.

The mimic (same architecture as the adversary's policy) is trained on every PPO
minibatch to minimise KL(π_behaviour || π_mimic); the bonus of a state is
``KL(π_behaviour(·|s) || π_mimic(·|s))`` with the mimic as it was before the update, so
the adversary is paid for behaviour its own recent past does not explain.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from ..ppo import GaussianPolicy, gaussian_kl, make_adam
from .base import Bonus, Normalisers

if TYPE_CHECKING:
    from ..rollout import Rollout


class Divergence:
    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], lr: float, max_grad_norm: float):
        self.mimic = GaussianPolicy(obs_dim, act_dim, hidden)
        self.opt = make_adam(self.mimic, lr)
        self.max_grad_norm = max_grad_norm

    def bonus(self, obs: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            m_mean, m_log_std = self.mimic(obs)
            return gaussian_kl(mean, log_std, m_mean, m_log_std).numpy()

    def update(self, obs: torch.Tensor, mean: torch.Tensor, log_std: torch.Tensor) -> float:
        m_mean, m_log_std = self.mimic(obs)
        loss = gaussian_kl(mean, log_std, m_mean, m_log_std).mean()
        self.opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.mimic.parameters(), self.max_grad_norm)
        self.opt.step()
        return loss.item()

    def state_dict(self) -> dict[str, Any]:
        return {"mimic": self.mimic.state_dict(), "opt": self.opt.state_dict()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.mimic.load_state_dict(d["mimic"])
        self.opt.load_state_dict(d["opt"])


class DivergenceBonus(Bonus):
    """IMAP-D as the trainer's :class:`~.base.Bonus`: the bonus of each transition from the mimic as it
    stands before the update; the mimic is then fitted on every PPO minibatch to π_behaviour, the
    policy as it was when the batch was collected."""

    active = True

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...], lr: float, max_grad_norm: float):
        self.divergence = Divergence(obs_dim, act_dim, hidden, lr, max_grad_norm)
        self._obs: torch.Tensor | None = None
        self._behaviour: tuple[torch.Tensor, torch.Tensor] | None = None

    def rewards(self, batch: Rollout, norms: Normalisers, policy: GaussianPolicy) -> np.ndarray:
        obs = torch.from_numpy(batch.flat("obs"))
        with torch.no_grad():
            mean, log_std = policy(obs)
        return self.divergence.bonus(obs, mean, log_std).astype(np.float64)

    def before_update(self, obs: torch.Tensor, policy: GaussianPolicy) -> None:
        with torch.no_grad():  # π_behaviour; cloned: log_std is a view of a parameter Adam updates
            mean, log_std = (t.clone() for t in policy(obs))
        self._obs, self._behaviour = obs, (mean, log_std)

    def after_minibatch(self, idx: torch.Tensor) -> float | None:
        assert self._obs is not None and self._behaviour is not None
        mean, log_std = self._behaviour
        return self.divergence.update(self._obs[idx], mean[idx], log_std[idx])

    def state_dict(self) -> dict[str, Any]:
        return {"divergence": self.divergence.state_dict()}

    def load_state_dict(self, d: dict[str, Any]) -> None:
        self.divergence.load_state_dict(d["divergence"])
