"""Victims: the :class:`Victim` protocol and loaders, selected by a spec string.

==========================  ===============================================================
spec                        loader
==========================  ===============================================================
``builtin:hopper``          the small Hopper victim shipped with imap-rl (no zoo needed)
``zoo:PPO/hopper``          a public zoo victim (sha256-verified, restricted unpickling)
``atla:FILE.model``         an ATLA-format checkpoint (PPO/ATLA/SA-PPO/RADIAL/WocaR, MLP/LSTM)
``gym_compete:FILE.pkl``    a gym_compete agent-zoo parameter file (MLP or LSTM layout)
``sb3:MODEL.zip[+VN.pkl]``  a Stable-Baselines3 PPO/A2C model, optionally with VecNormalize
``trained:NAME``            a victim made by ``imap-rl train-victim`` (its card checked, sha256-verified)
``native:FILE.npz``         imap-rl's pickle-free MLP victim format
``torchscript:FILE.pt``     a TorchScript module mapping observations to actions
``onnx:FILE.onnx``          an ONNX model mapping observations to actions
``py:MODULE:ATTR``          a Python callable ``f(obs_batch) -> actions`` or a Victim
``waypoints:SPEC``          an AntMaze victim: the ``ant-waypoints`` victim SPEC steered by a maze planner
==========================  ===============================================================
"""

from __future__ import annotations

import importlib
from pathlib import Path

from ...errors import ImapError
from ..tasks import GameTask, Task
from ..zoo.manifest import ZooEntry
from .base import MlpVictim, ObsNormalizer, Victim
from .scripted import CallableVictim

__all__ = ["CallableVictim", "MlpVictim", "ObsNormalizer", "Victim", "check_spec", "load_victim"]

#: The victim spec schemes, each with the form of what follows its colon (``imap-rl evaluate --victim`` draws
#: its help from here, so a scheme added here is named there).
SCHEMES: dict[str, str] = {
    "builtin": "hopper",
    "zoo": "PPO/hopper",
    "atla": "F",
    "gym_compete": "F",
    "sb3": "M.zip[+VN.pkl]",
    "trained": "NAME (made by imap-rl train-victim)",
    "native": "F",
    "torchscript": "F",
    "onnx": "F",
    "py": "MOD:ATTR",
    "waypoints": "SPEC (an ant-waypoints victim steered through an ant maze)",
}


def _zoo_victim_entry(name: str) -> ZooEntry:
    """The manifest entry of zoo victim ``name`` (an ImapError for an unknown name or a released attacker)."""
    from ..zoo import find_entry, resolve_alias

    entry = find_entry(resolve_alias(name))
    if entry.path.startswith("mujoco_robust/attackers/"):
        raise ImapError(
            f"{entry.path} is a released attacker, not a victim: evaluate it with "
            f"--adversary released:{entry.path} against the victim it attacks"
        )
    return entry


def _load_zoo(name: str, zoo_dir: Path | None) -> Victim:
    from ..zoo import read_verified
    from .atla import load_checkpoint, victim_from_checkpoint
    from .gym_compete import unpickle_parameters, victim_from_parameters

    entry = _zoo_victim_entry(name)
    data, path = read_verified(entry, zoo_dir)  # sha256 checked before deserialisation
    desc = f"zoo:{entry.path} (sha256 {entry.sha256[:12]})"
    if entry.path.startswith("multicomp/"):
        return victim_from_parameters(unpickle_parameters(data), description=desc)
    return victim_from_checkpoint(load_checkpoint(data), desc)


def _read(path: str) -> bytes:
    p = Path(path)
    if not p.is_file():
        raise ImapError(f"victim file not found: {p}")
    return p.read_bytes()


def _scheme(spec: str) -> tuple[str, str]:
    """``spec`` split into its scheme and the rest (an ImapError where the scheme is missing or unknown)."""
    scheme, sep, rest = spec.partition(":")
    if not sep:
        raise ImapError(
            f"victim spec '{spec}' needs a scheme, e.g. zoo:PPO/hopper or builtin:hopper "
            f"(schemes: {', '.join(SCHEMES)})"
        )
    if scheme not in SCHEMES:
        raise ImapError(f"unknown victim scheme '{scheme}'; choose from {', '.join(SCHEMES)}")
    return scheme, rest


def _builtin_file(name: str) -> Path:
    """The file of built-in victim ``name`` (an ImapError where there is none)."""
    from .native import builtin_path

    path = builtin_path(name)
    if not path.is_file():
        raise ImapError(f"no built-in victim for '{name}'; built-in victims: hopper")
    return path


def check_spec(spec: str) -> None:
    """What can be told of a victim spec without reading its files (a study checks its specs before any cell
    runs, where the machines that run the cells may hold files this one lacks): a known scheme, a zoo name in
    the manifest, a built-in victim that exists; ``waypoints:`` checks the spec it wraps."""
    scheme, rest = _scheme(spec)
    if scheme == "zoo":
        _zoo_victim_entry(rest)
    elif scheme == "builtin" and rest:  # without a name the task's own is meant
        _builtin_file(rest)
    elif scheme == "waypoints":
        check_spec(rest)


def load_victim(spec: str | Victim, task: Task | GameTask | None = None, *, zoo_dir: Path | None = None) -> Victim:
    """Resolve a victim spec (see module doc) and check it fits ``task`` (a Victim object is checked and returned)."""
    if not isinstance(spec, str):
        name = getattr(spec, "description", type(spec).__name__)
        for attr in ("obs_dim", "act_dim", "obs_clip", "reset", "normalize", "act"):
            if not hasattr(spec, attr):
                raise ImapError(f"victim object {name} lacks '{attr}' (see imap_rl.envs.victims.Victim)")
        given = _check_fits(spec, name, task)
        if not hasattr(given, "files"):
            given.files = {}  # type: ignore[attr-defined]
        return given
    scheme, rest = _scheme(spec)
    victim: Victim
    if scheme == "builtin":
        from .native import load_native_mlp

        name = rest or (task.name if task else "hopper")
        victim = load_native_mlp(_builtin_file(name))
        victim.description = f"builtin:{name}"
    elif scheme == "zoo":
        victim = _load_zoo(rest, zoo_dir)
    elif scheme == "atla":
        from .atla import load_checkpoint, victim_from_checkpoint

        victim = victim_from_checkpoint(load_checkpoint(_read(rest)), f"atla:{rest}")
    elif scheme == "gym_compete":
        from .gym_compete import unpickle_parameters, victim_from_parameters

        victim = victim_from_parameters(unpickle_parameters(_read(rest)), description=f"gym_compete:{rest}")
    elif scheme == "sb3":
        from .sb3 import load_sb3

        model, _, vecnorm = rest.partition("+")
        victim = load_sb3(Path(model), Path(vecnorm) if vecnorm else None)
    elif scheme == "trained":
        from .trained import load_trained

        victim = load_trained(rest, task)
    elif scheme == "waypoints":
        from .waypoints import load_waypoint_victim

        victim = load_waypoint_victim(rest, task)
    elif scheme == "native":
        from .native import load_native_mlp

        victim = load_native_mlp(Path(rest))
    elif scheme in ("torchscript", "onnx", "py"):
        if task is None:
            raise ImapError(f"a {scheme} victim needs a task to know its observation and action sizes")
        if scheme == "torchscript":
            from .scripted import load_torchscript

            victim = load_torchscript(Path(rest), task.obs_dim, task.act_dim)
        elif scheme == "onnx":
            from .scripted import load_onnx

            victim = load_onnx(Path(rest), task.obs_dim, task.act_dim)
        else:
            victim = _load_python(rest, task)
    victim = _check_fits(victim, spec, task)
    victim.files = _file_digests(scheme, rest, zoo_dir)  # type: ignore[attr-defined]
    return victim


def _file_digests(scheme: str, rest: str, zoo_dir: Path | None) -> dict[str, str]:
    """The files a victim spec was read from and their sha256 (a run refuses to resume when one changed)."""
    import hashlib

    if scheme == "waypoints":  # the files of the ant it steers
        inner, _, inner_rest = rest.partition(":")
        return _file_digests(inner, inner_rest, zoo_dir)
    if scheme == "zoo":
        from ..zoo import find_entry, resolve_alias
        from ..zoo.manifest import locate

        entry = find_entry(resolve_alias(rest))
        where = locate(entry, zoo_dir)
        return {f"zoo:{entry.path}" if where is None else str(where): entry.sha256}
    if scheme == "trained":
        from .trained import trained_files

        return trained_files(rest)
    if scheme == "builtin":
        from .native import builtin_path

        paths = [builtin_path(rest or "hopper")]
    elif scheme == "sb3":
        model, _, vecnorm = rest.partition("+")
        paths = [Path(model)] + ([Path(vecnorm)] if vecnorm else [])
    elif scheme == "py":
        module = importlib.import_module(rest.partition(":")[0])
        paths = [Path(module.__file__)] if module.__file__ else []
    else:
        paths = [Path(rest)]
    return {str(p): hashlib.sha256(p.read_bytes()).hexdigest() for p in paths if p.is_file()}


def _check_fits(victim: Victim, spec: str, task: Task | GameTask | None) -> Victim:
    from ..tasks import GoalTask

    if isinstance(task, GoalTask) and victim.obs_dim != task.obs_dim:
        raise ImapError(
            f"victim {spec} expects {victim.obs_dim}-dim observations, but task {task.name} is goal-conditioned: "
            f"its victims read achieved_goal, desired_goal and observation as one {task.obs_dim}-dim vector "
            "(train one with imap-rl train-victim --her)"
        )
    if task is not None and victim.obs_dim != task.obs_dim:
        raise ImapError(
            f"victim {spec} expects {victim.obs_dim}-dim observations, but task {task.name} gives {task.obs_dim}"
        )
    if task is not None and victim.act_dim != task.act_dim:
        raise ImapError(
            f"victim {spec} outputs {victim.act_dim}-dim actions, but task {task.name} takes {task.act_dim}"
        )
    return victim


def _load_python(target: str, task: Task | GameTask) -> Victim:
    module_name, _, attr = target.partition(":")
    if not attr:
        raise ImapError(f"py victim '{target}' must be MODULE:ATTR")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ImapError(f"cannot import victim {target}: {exc}") from exc
    if isinstance(obj, Victim):
        return obj
    if not callable(obj):
        raise ImapError(f"py victim {target} is neither a Victim nor callable")
    return CallableVictim(obj, task.obs_dim, task.act_dim, description=f"py:{target}")
