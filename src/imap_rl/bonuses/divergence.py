"""Divergence (D) bonus: a mimic policy chases the adversary; the bonus is how far it lags.

The mimic (same architecture as the adversary's policy) is trained on every PPO
minibatch to minimise KL(π_behaviour || π_mimic); the bonus of a state is
``KL(π_behaviour(·|s) || π_mimic(·|s))`` with the mimic as it was before the update, so
the adversary is paid for behaviour its own recent past does not explain.
"""
from __future__ import annotations

import numpy as np
import torch

from ..ppo import GaussianPolicy, gaussian_kl, make_adam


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

    def state_dict(self) -> dict[str, object]:
        return {"mimic": self.mimic.state_dict(), "opt": self.opt.state_dict()}

    def load_state_dict(self, d: dict[str, object]) -> None:
        self.mimic.load_state_dict(d["mimic"])  # type: ignore[arg-type]
        self.opt.load_state_dict(d["opt"])  # type: ignore[arg-type]
