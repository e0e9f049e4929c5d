"""A training's resumable checkpoints: the files written every ``--checkpoint-every`` steps, ``progress.json``
with their sha256 and the settings, and resuming from them.

Nothing in a checkpoint is a pickle that could run code: ``checkpoint-STEP.pt`` holds the networks' and
optimisers' state dicts, SAC's entropy coefficient, the step counters and the VecNormalize statistics as tensors
(read back with ``torch.load(weights_only=True)``), and ``checkpoint-STEP-replay.npz`` (SAC) the replay buffer's
numeric arrays (``numpy.load(allow_pickle=False)``). Beside them SB3's model zip and VecNormalize file of the same
step are written for measuring a training as it goes (``evaluate --victim sb3:MODEL+VECNORMALIZE`` reads them
pickle-free); a resume never reads them. A resume builds the model afresh from the settings, exactly as
a new training does, and copies that state into it; a file planted in the folder can change numbers, never run
code. What a resume does not carry over: the environments' states (each env starts a new episode) and the random
generators' states, as with SB3's own ``save``/``load``.

The sha256 in ``progress.json`` guards against a torn or damaged file, not against someone who can write the
folder (they can rewrite ``progress.json`` too): the registry folder is trusted, and a registry writable by group or
others is refused (:func:`check_private`).
"""

from __future__ import annotations

import json
import operator
import stat
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..envs.victims.trained import sha256
from ..errors import ImapError
from ..io import atomic_write_json
from .config import TrainVictimConfig

PROGRESS = "progress.json"
CHECKPOINT_FORMAT = "imap-rl/victim-checkpoint-2"
"""``progress.json``'s ``format``: the pickle-free checkpoint files of this module."""
COUNTERS = ("num_timesteps", "_n_updates", "_episode_num")
"""The model's step counters a checkpoint keeps."""


def check_private(root: Path) -> None:
    """Refuse a registry folder that users other than its owner may write (they could plant a checkpoint)."""
    if not root.is_dir():
        return  # made by this training, with the user's umask
    mode = root.stat().st_mode
    if mode & (stat.S_IWGRP | stat.S_IWOTH) and not mode & stat.S_ISVTX:
        raise ImapError(
            f"the victim registry {root} is writable by group or others (mode {stat.filemode(mode)}); "
            f"a trained victim's files are trusted from it: run chmod go-w {root}, or choose another $IMAP_RL_VICTIMS"
        )


def _checkpoint_files(step: int, off_policy: bool) -> dict[str, str]:
    names = {  # the state a resume reads; the model and statistics as SB3 writes them, for measuring only
        "state": f"checkpoint-{step}.pt",
        "model": f"checkpoint-{step}-model.zip",
        "vecnormalize": f"checkpoint-{step}-vecnormalize.pkl",
    }
    return names | ({"replay_buffer": f"checkpoint-{step}-replay.npz"} if off_policy else {})


def _rms_state(rms: Any) -> dict[str, Any]:
    import numpy as np
    import torch

    mean, var = (torch.from_numpy(np.array(a, np.float64)) for a in (rms.mean, rms.var))
    return {"mean": mean, "var": var, "count": float(rms.count)}


def model_state(model: Any) -> dict[str, Any]:
    """The model's state as tensors and plain numbers: its networks' and optimisers' state dicts (SB3's
    ``_get_torch_save_params``), SAC's entropy coefficient, the counters and its VecNormalize statistics."""
    import torch

    modules, variables = model._get_torch_save_params()
    venv = model.get_vec_normalize_env()
    obs = venv.obs_rms
    return {
        "format": CHECKPOINT_FORMAT,
        "state_dicts": {name: operator.attrgetter(name)(model).state_dict() for name in modules},
        "variables": {name: operator.attrgetter(name)(model).detach().clone() for name in variables},
        "counters": {name: int(getattr(model, name)) for name in COUNTERS},
        "vecnormalize": {
            "obs_rms": {k: _rms_state(v) for k, v in obs.items()} if isinstance(obs, dict) else _rms_state(obs),
            "ret_rms": _rms_state(venv.ret_rms),
            "returns": torch.from_numpy(venv.returns.copy()),
        },
    }


def _buffer_arrays(buffer: Any) -> dict[str, Any]:
    """The replay buffer's numeric arrays (only the rows it filled) and scalars, by attribute name
    (``name/key`` for a dict of arrays, ``@name`` for a scalar)."""
    import numpy as np

    rows = buffer.buffer_size if buffer.full else buffer.pos
    out: dict[str, Any] = {}
    for name, value in vars(buffer).items():
        arrays = value if isinstance(value, dict) else {None: value}
        if all(isinstance(a, np.ndarray) and a.dtype.kind in "biuf" for a in arrays.values()) and arrays:
            for key, a in arrays.items():
                out[name if key is None else f"{name}/{key}"] = a[:rows] if a.shape[:1] == (buffer.buffer_size,) else a
        elif isinstance(value, (bool, int, float, np.integer, np.floating)) and name != "buffer_size":
            out[f"@{name}"] = np.asarray(value)  # (the size is the fresh buffer's: a resume may extend it)
    return out


def _save_checkpoint(
    cfg: TrainVictimConfig, staging: Path, model: Any, seconds: float, init: dict[str, Any] | None = None
) -> None:
    """New files first, then ``progress.json`` naming them (atomically), then the older files go."""
    import numpy as np
    import torch

    step = int(model.num_timesteps)
    files = _checkpoint_files(step, hasattr(model, "replay_buffer"))
    torch.save(model_state(model), staging / files["state"])
    model.save(staging / files["model"])  # never loaded by a resume: read pickle-free by ``evaluate --victim sb3:``
    model.get_vec_normalize_env().save(str(staging / files["vecnormalize"]))
    if "replay_buffer" in files:
        with open(staging / files["replay_buffer"], "wb") as f:
            np.savez(f, **_buffer_arrays(model.replay_buffer))
    record = {
        "format": CHECKPOINT_FORMAT,
        "config": asdict(cfg),
        "steps": step,
        "training_seconds": seconds,
        "files": files,
        "sha256": {k: sha256(staging / v) for k, v in files.items()},
        **({"init": init} if init else {}),
    }
    atomic_write_json(staging / PROGRESS, record)
    keep = set(files.values())
    for old in staging.glob("checkpoint-*"):
        if old.name not in keep:
            old.unlink(missing_ok=True)


RUN_ONLY = ("torch_threads", "steps")
"""Fields of :class:`TrainVictimConfig` a resume may change: how a training runs, and how long (``steps``: a
training may be extended, or cut short down to its checkpoint's steps; SB3's default schedules are constant)."""


def _settings(config: dict[str, Any]) -> dict[str, Any]:
    """The settings a resume must share, a field a checkpoint's config predates taking its default."""
    return {k: v for k, v in {**asdict(TrainVictimConfig()), **config}.items() if k not in RUN_ONLY}


def _read_progress(staging: Path, cfg: TrainVictimConfig) -> dict[str, Any] | None:
    """The last checkpoint of a partial training of ``cfg`` (None: none to resume); other settings are refused."""
    path = staging / PROGRESS
    if not path.is_file():
        return None
    try:
        record = json.loads(path.read_text())
        same = _settings(record["config"]) == _settings(asdict(cfg))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ImapError(f"{path} is unreadable ({exc}); remove {staging} to start afresh") from None
    if record.get("format") != CHECKPOINT_FORMAT:
        raise ImapError(
            f"{path} is a checkpoint of an older imap-rl (SB3 pickles, which are never loaded); "
            f"remove {staging} to start afresh"
        )
    if not same:
        raise ImapError(
            f"a partial training of {cfg.registry_name} with other settings is in {staging} "
            f"({record['config']}); run it with those settings to resume, or remove the folder"
        )
    for key, file in record["files"].items():
        p = staging / file
        if not p.is_file() or sha256(p) != record["sha256"][key]:
            raise ImapError(f"{p} does not match {path}; refusing to resume from it (remove {staging})")
    if cfg.steps < int(record["steps"]):
        raise ImapError(
            f"--steps {cfg.steps} is below the {record['steps']} steps of the checkpoint in {staging}; "
            f"ask for {record['steps']} or more to resume from it"
        )
    return dict(record)


def _resume(cfg: TrainVictimConfig, staging: Path, record: dict[str, Any], model: Any) -> None:
    """Copy the checkpoint in ``record`` (sha256-checked files of this training) into ``model``, a fresh model of
    ``cfg`` built as a new training builds it, and into its VecNormalize; nothing read can run code."""
    import numpy as np
    import torch

    files = record["files"]
    path = staging / files["state"]
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        for name, sd in state["state_dicts"].items():
            operator.attrgetter(name)(model).load_state_dict(sd)
        with torch.no_grad():
            for name, value in state["variables"].items():
                operator.attrgetter(name)(model).copy_(value)
        for name in COUNTERS:
            setattr(model, name, int(state["counters"][name]))
        _load_vecnormalize(model.get_vec_normalize_env(), state["vecnormalize"])
    except ImapError:
        raise
    except Exception as exc:  # weights_only refuses anything but tensors and plain containers: a payload lands here
        first = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
        why = f"{type(exc).__name__}: {first}"
        raise ImapError(f"{path} is not a checkpoint of this training ({why}); remove {staging}") from None
    if "replay_buffer" in files:
        buffer_path = staging / files["replay_buffer"]
        try:
            with np.load(buffer_path, allow_pickle=False) as arrays:
                _load_buffer(model.replay_buffer, {k: arrays[k] for k in arrays.files})
        except ImapError:
            raise
        except Exception as exc:
            first = (str(exc).splitlines() or [type(exc).__name__])[0][:200]
            why = f"{buffer_path} is not a replay buffer of this training ({first})"
            raise ImapError(f"{why}; remove {staging}") from None


def _load_rms(rms: Any, saved: dict[str, Any]) -> None:
    import numpy as np

    mean, var = np.array(saved["mean"].numpy(), np.float64), np.array(saved["var"].numpy(), np.float64)
    if mean.shape != np.shape(rms.mean) or var.shape != np.shape(rms.var):
        raise ValueError(f"statistics of shape {mean.shape}, not {np.shape(rms.mean)}")
    rms.mean, rms.var, rms.count = mean, var, float(saved["count"])


def _load_vecnormalize(venv: Any, saved: dict[str, Any]) -> None:
    obs = venv.obs_rms
    if isinstance(obs, dict):
        if sorted(saved["obs_rms"]) != sorted(obs):
            raise ValueError(f"observation keys {sorted(saved['obs_rms'])}, not {sorted(obs)}")
        for k in obs:
            _load_rms(obs[k], saved["obs_rms"][k])
    else:
        _load_rms(obs, saved["obs_rms"])
    _load_rms(venv.ret_rms, saved["ret_rms"])
    returns = saved["returns"].numpy()
    if returns.shape != venv.returns.shape:
        raise ValueError(f"{returns.shape[0]} environments' returns, not {venv.returns.shape[0]}")
    venv.returns = returns.astype(venv.returns.dtype)


def _load_buffer(buffer: Any, arrays: dict[str, Any]) -> None:
    """Write the arrays and scalars of :func:`_buffer_arrays` back into ``buffer``, each checked against the
    attribute it replaces (dtype, and shape or its filled rows)."""
    import numpy as np

    expected = set(_buffer_arrays(buffer)) - {k for k in _buffer_arrays(buffer) if k.startswith("@")}
    if missing := expected - set(arrays):
        raise ImapError(f"the replay buffer checkpoint lacks {sorted(missing)}")
    for key, value in arrays.items():
        if key.startswith("@"):
            name = key[1:]
            current = getattr(buffer, name, None)
            if not isinstance(current, (bool, int, float, np.integer, np.floating)) or value.shape != ():
                raise ValueError(f"{key} is not a scalar of the replay buffer")
            setattr(buffer, name, type(current)(value.item()))
            continue
        name, _, sub = key.partition("/")
        target = getattr(buffer, name, None)
        target = target.get(sub) if isinstance(target, dict) else target
        if not isinstance(target, np.ndarray) or target.dtype != value.dtype or target.shape[1:] != value.shape[1:]:
            raise ValueError(f"{key} does not fit the replay buffer")
        rows = target.shape[0] == buffer.buffer_size  # rows of the buffer: its filled ones were kept
        if value.shape[0] > target.shape[0] or (not rows and value.shape != target.shape):
            raise ValueError(f"{key} holds {value.shape[0]} rows, not the buffer's {target.shape[0]}")
        target[: value.shape[0]] = value
