"""Loader for Stable-Baselines3 models (PPO, A2C and SAC ``MlpPolicy``) and VecNormalize stats.

``PPO.load`` would cloudpickle-load parts of the zip; we never do. The weights come from
``policy.pth`` through ``torch.load(weights_only=True)``; the architecture from the
state-dict keys and the readable ``activation_fn`` entry of the ``data`` JSON; the
action bounds and the VecNormalize statistics through the restricted unpickler.
"""

from __future__ import annotations

import base64
import io
import json
import pickle
import warnings
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import ImapError
from .base import MlpVictim, ObsNormalizer, SquashedMlpVictim
from .safe_pickle import RNG_MODULES, Inert, restricted_loads

_SB3_INERT = (
    "gymnasium.spaces",
    "gym.spaces",
    "stable_baselines3.common.vec_env.vec_normalize",
    "stable_baselines3.common.running_mean_std",
    RNG_MODULES,
)
_ACTIVATIONS = {"Tanh": "tanh", "ReLU": "relu"}


def _unpickle_b64(s: str) -> Any:
    return restricted_loads(base64.b64decode(s), inert_prefixes=_SB3_INERT)


def _read_vecnormalize(path: Path) -> Inert:
    """The pickled VecNormalize of ``path``, restricted-unpickled (its state only, as :class:`Inert`)."""
    path = Path(path)
    if not path.is_file():
        raise ImapError(f"VecNormalize file not found: {path}")
    try:
        return restricted_loads(path.read_bytes(), inert_prefixes=_SB3_INERT)
    except ImapError as exc:
        raise ImapError(f"{path}: {exc}") from None


def load_vecnormalize(path: Path) -> ObsNormalizer:
    vn = _read_vecnormalize(path)
    try:
        rms = vn.get("obs_rms")
        if isinstance(rms, dict):  # dict observations (goal-conditioned tasks): one normaliser per key
            keys = sorted(rms)  # the observation's key order (imap_rl.envs.tasks.goals)
            if list(vn.get("norm_obs_keys") or keys) != keys:
                raise ImapError(f"{path}: only VecNormalize files that normalise every observation key are supported")
            mean = np.concatenate([np.asarray(rms[k].get("mean"), np.float64).ravel() for k in keys])
            var = np.concatenate([np.asarray(rms[k].get("var"), np.float64).ravel() for k in keys])
        else:
            mean, var = np.asarray(rms.get("mean"), np.float64), np.asarray(rms.get("var"), np.float64)
        eps, clip = float(vn.get("epsilon")), float(vn.get("clip_obs"))
        norm_obs = bool(vn.get("norm_obs"))
    except (KeyError, AttributeError) as exc:
        raise ImapError(f"{path} is not a VecNormalize file: {exc}") from exc
    if not norm_obs:
        return ObsNormalizer.identity(mean.shape[0])
    return ObsNormalizer(mean, np.sqrt(var + eps), clip)


RunningStats = tuple[np.ndarray, np.ndarray, float]
"""A VecNormalize running mean, variance and count."""


def read_vecnormalize_stats(path: Path) -> tuple[dict[str, RunningStats] | RunningStats, RunningStats | None]:
    """The running statistics of VecNormalize file ``path`` (restricted-unpickled): the observations' (one per
    key for dict observations) and the returns' (None where it kept none)."""

    def stats(rms: Any) -> RunningStats:
        mean, var = np.asarray(rms.get("mean"), np.float64), np.asarray(rms.get("var"), np.float64)
        return mean, var, float(rms.get("count"))

    vn = _read_vecnormalize(path)
    try:
        rms = vn.get("obs_rms")
        obs = {str(k): stats(v) for k, v in rms.items()} if isinstance(rms, dict) else stats(rms)
        try:
            ret = stats(vn.get("ret_rms"))
        except KeyError:
            ret = None
    except (KeyError, AttributeError, TypeError, ValueError) as exc:
        raise ImapError(f"{path} is not a VecNormalize file: {exc}") from exc
    return obs, ret


def read_sb3_zip(path: Path, member: str = "policy.pth") -> tuple[dict[str, Any], dict[str, Any]]:
    """The ``data`` JSON and the tensors of ``member`` (``policy.pth``, or ``pytorch_variables.pth``: SAC's
    entropy coefficient) of SB3 model zip ``path``, read without unpickling anything but tensors."""
    import torch

    path = Path(path)
    if path.is_dir():
        raise ImapError(f"SB3 model {path} is a directory, not a file")
    if not path.is_file():
        raise ImapError(f"SB3 model not found: {path}")
    if path.stat().st_size == 0:
        raise ImapError(f"{path} is empty (0 bytes), not a Stable-Baselines3 model zip")
    try:
        with zipfile.ZipFile(path) as z, warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch warns about pickle protocols on the way to refusing
            data = json.loads(z.read("data"))
            state = torch.load(io.BytesIO(z.read(member)), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        # weights_only admits tensors and plain containers only: a pickle that would run code lands here
        raise ImapError(
            f"{path} refused: its {member} holds objects other than tensors (a pickle that could "
            "run code); it was not loaded"
        ) from None
    except (zipfile.BadZipFile, KeyError, json.JSONDecodeError, RuntimeError, EOFError, ValueError, OSError) as exc:
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
        raise ImapError(f"{path} is not a Stable-Baselines3 model zip ({type(exc).__name__}: {first})") from None
    if not isinstance(data, dict) or not isinstance(state, dict):
        raise ImapError(f"{path} is not a Stable-Baselines3 model zip (its data or {member} is not a mapping)")
    return data, state


def load_sb3(path: Path, vecnormalize: Path | None = None) -> MlpVictim:
    path = Path(path)
    data, state = read_sb3_zip(path)
    if "actor.mu.weight" in state:
        return _load_sac(path, data, state, vecnormalize)
    try:
        if "action_net.weight" not in state or "mlp_extractor.policy_net.0.weight" not in state:
            raise ImapError(
                f"{path}: only MlpPolicy models of PPO, A2C and SAC are supported; found parameters {sorted(state)[:6]}"
            )
        act_name = str(data.get("policy_kwargs", {}).get("activation_fn", "Tanh")).rstrip("'>").rsplit(".", 1)[-1]
        if act_name not in _ACTIVATIONS:
            raise ImapError(f"{path}: unsupported activation {act_name}; supported: {', '.join(_ACTIVATIONS)}")
        idx = sorted({int(k.split(".")[2]) for k in state if k.startswith("mlp_extractor.policy_net.")})
        weights = [state[f"mlp_extractor.policy_net.{i}.weight"].numpy() for i in idx]
        weights.append(state["action_net.weight"].numpy())
        biases = [state[f"mlp_extractor.policy_net.{i}.bias"].numpy() for i in idx] + [state["action_net.bias"].numpy()]
        low, high = _action_bounds(data)
        obs_dim = weights[0].shape[1]
        normalizer = load_vecnormalize(vecnormalize) if vecnormalize else ObsNormalizer.identity(obs_dim)
        desc = f"sb3:{path}" + (f"+{vecnormalize}" if vecnormalize else "")
        return MlpVictim(
            weights,
            biases,
            normalizer,
            state["log_std"].numpy(),
            activation=_ACTIVATIONS[act_name],
            action_low=low,
            action_high=high,
            description=desc,
        )
    except ImapError:
        raise
    except (KeyError, AttributeError, TypeError, IndexError, ValueError) as exc:  # a zip that is not an SB3 model
        raise ImapError(f"{path} is not a supported Stable-Baselines3 model ({type(exc).__name__}: {exc})") from None


def _action_bounds(data: dict[str, Any]) -> tuple[np.ndarray | None, np.ndarray | None]:
    space = _unpickle_b64(data["action_space"][":serialized:"])
    if isinstance(space, Inert):
        return np.asarray(space.get("low"), np.float32), np.asarray(space.get("high"), np.float32)
    return None, None


def _load_sac(path: Path, data: dict[str, Any], state: dict[str, Any], vecnormalize: Path | None) -> MlpVictim:
    """SB3 SAC's actor: ``latent_pi`` (Linear + activation layers), ``mu`` and ``log_std`` heads, tanh-squashed."""
    try:
        act_name = str(data.get("policy_kwargs", {}).get("activation_fn", "ReLU")).rstrip("'>").rsplit(".", 1)[-1]
        if act_name not in _ACTIVATIONS:
            raise ImapError(f"{path}: unsupported activation {act_name}; supported: {', '.join(_ACTIVATIONS)}")
        if data.get("policy_kwargs", {}).get("use_sde"):
            raise ImapError(f"{path}: SAC with gSDE exploration is not supported")
        layers = [k for k in state if k.startswith("actor.latent_pi.") and k.endswith(".weight")]
        idx = sorted({int(k.split(".")[2]) for k in layers})
        weights = [state[f"actor.latent_pi.{i}.weight"].numpy() for i in idx] + [state["actor.mu.weight"].numpy()]
        biases = [state[f"actor.latent_pi.{i}.bias"].numpy() for i in idx] + [state["actor.mu.bias"].numpy()]
        low, high = _action_bounds(data)
        obs_dim = weights[0].shape[1]
        normalizer = load_vecnormalize(vecnormalize) if vecnormalize else ObsNormalizer.identity(obs_dim)
        act_dim = weights[-1].shape[0]
        return SquashedMlpVictim(
            weights,
            biases,
            normalizer,
            np.zeros(act_dim, np.float32),
            activation=_ACTIVATIONS[act_name],
            action_low=low,
            action_high=high,
            description=f"sb3:{path}" + (f"+{vecnormalize}" if vecnormalize else ""),
            log_std_weight=state["actor.log_std.weight"].numpy(),
            log_std_bias=state["actor.log_std.bias"].numpy(),
        )
    except ImapError:
        raise
    except (KeyError, AttributeError, TypeError, IndexError, ValueError) as exc:
        why = f"{type(exc).__name__}: {exc}"
        raise ImapError(f"{path} is not a supported Stable-Baselines3 SAC model ({why})") from None
