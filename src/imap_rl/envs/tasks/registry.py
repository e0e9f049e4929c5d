"""The single-agent tasks of the paper, with the settings that reproduce the zoo victims.

* v4 dynamics (Gymnasium ``*-v4``): the public victims were trained on them;
  Walker2d-v5 changed foot friction and Hopper-v5 returns differ by 1 per episode.
* Ant uses ``use_contact_forces=True`` for the 111-dim observation of the zoo victims.
* ε is the radius of the ℓ∞ ball in the victim's normalised observation space.
* The adversary's extrinsic reward is a black-box surrogate of victim failure computed
  from the forward velocity only, never the victim's training reward (docs/design.md, "Objective"):
  ``r_ex = vel_coef·vx + alive_coef`` per step.
* A sparse task (``sparse-hopper`` …) is a :class:`Goal` over a dense task: the episode ends when
  the victim reaches it (or falls), after at most 500 steps; the victim is scored by success (1/0)
  and the adversary's extrinsic reward is ``−success`` per step (the paper's ``−r̂_E``; docs/design.md says
  why not the authors' ``1 − success``). Every victim of the dense task serves its sparse task unchanged.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import gymnasium as gym
import mujoco
import numpy as np

from ...errors import ImapError

TaskKind = Literal["dense", "success", "game"]
"""How a task's victim is scored: ``dense`` (its return), ``success`` (sparse and goal-conditioned tasks: whether
it reaches its goal) or ``game`` (two-player games: who wins)."""


def _mujoco_warning(message: str) -> None:
    # Gymnasium's v4 XMLs use `settotalmass`, which MuJoCo >= 3.3 flags as deprecated on every
    # compile; the physics is unchanged, so that one notice is dropped, the rest go to `warnings`.
    if "settotalmass" not in message:
        warnings.warn(f"MuJoCo: {message}", RuntimeWarning, stacklevel=2)


mujoco.set_mju_user_warning(_mujoco_warning)


@dataclass(frozen=True)
class Goal:
    """The success criterion of a sparse task: the victim succeeds once ``coordinate ≥ threshold``."""

    coordinate: str
    """``x``: Gymnasium's ``info["x_position"]`` (the torso's x; Humanoid: the centre of mass);
    ``z``: the torso's height ``qpos[2]``; ``success``: the environment's own success flag
    (goal-conditioned tasks, :mod:`.goals`), reached at 1."""
    threshold: float

    def __str__(self) -> str:
        if self.coordinate == "success":
            return "goal reached (env flag)"
        return f"{self.coordinate} ≥ {self.threshold:g}"


@dataclass(frozen=True)
class Task:
    name: str
    env_id: str
    obs_dim: int
    act_dim: int
    eps: float
    #: surrogate reward ``r_ex = vel_coef * vx + alive_coef`` (per step)
    vel_coef: float
    alive_coef: float
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    max_episode_steps: int = 1000
    default_victim: str = ""
    goal: Goal | None = None
    """Sparse tasks: the victim's success criterion (the episode ends on success)."""
    victim_task: str = ""
    """The dense task whose victims serve this one (default: this task)."""

    @property
    def kind(self) -> TaskKind:
        """``success`` where episodes end in success or failure (the victim is scored by its success rate),
        else ``dense``."""
        return "success" if self.goal is not None else "dense"

    is_game = False

    @property
    def success_task(self) -> bool:
        """Whether episodes end in success or failure (``kind != "dense"``)."""
        return self.kind != "dense"

    @property
    def victims_of(self) -> str:
        return self.victim_task or self.name

    def make_env(self, render_mode: str | None = None) -> gym.Env:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # v4 deprecation notice: v4 is chosen on purpose (see module doc)
            env = gym.make(
                self.env_id, render_mode=render_mode, max_episode_steps=self.max_episode_steps, **self.env_kwargs
            )
        assert env.observation_space.shape == (self.obs_dim,), env.observation_space.shape
        return env

    @staticmethod
    def forward_velocity(info: dict[str, Any]) -> float:
        """Forward velocity of the agent's root along x, as reported by the MuJoCo env."""
        return float(info["x_velocity"])

    def surrogate_reward(self, vx: np.ndarray | float) -> np.ndarray:
        return self.vel_coef * np.asarray(vx, dtype=np.float64) + self.alive_coef

    @staticmethod
    def from_env(
        make_env: Callable[[], gym.Env],
        *,
        name: str,
        eps: float,
        vel_coef: float = -1.0,
        alive_coef: float = 0.0,
        velocity: Callable[[dict[str, Any]], float] | None = None,
        default_victim: str = "",
    ) -> Task:
        """A task over any Gymnasium env with a flat Box observation and action (the observation and
        action threats; simulated with ``env.step``). The adversary's black-box reward per step is
        ``vel_coef·v + alive_coef`` with ``v = velocity(info)`` (default: ``info["x_velocity"]``, which
        Gymnasium's MuJoCo envs report); the episode limit is the env's own."""
        env = make_env()
        try:
            obs_space, act_space = env.observation_space, env.action_space
            if not (
                isinstance(obs_space, gym.spaces.Box)
                and isinstance(act_space, gym.spaces.Box)
                and len(obs_space.shape) == 1
                and len(act_space.shape) == 1
            ):
                raise ImapError(
                    f"Task.from_env({name}): needs flat Box observation and action spaces, got "
                    f"{obs_space} and {act_space}"
                )
            limit = env.spec.max_episode_steps if env.spec is not None and env.spec.max_episode_steps else 10**9
        finally:
            env.close()
        return EnvTask(
            name,
            f"{name}-custom",
            obs_space.shape[0],
            act_space.shape[0],
            eps=eps,
            vel_coef=vel_coef,
            alive_coef=alive_coef,
            max_episode_steps=limit,
            default_victim=default_victim,
            factory=make_env,
            velocity=velocity,
        )


@dataclass(frozen=True)
class EnvTask(Task):
    """A :class:`Task` built by :meth:`Task.from_env` from a user's env factory."""

    factory: Callable[[], gym.Env] | None = None
    velocity: Callable[[dict[str, Any]], float] | None = None

    def make_env(self, render_mode: str | None = None) -> gym.Env:
        assert self.factory is not None
        return self.factory()

    def forward_velocity(self, info: dict[str, Any]) -> float:  # type: ignore[override]
        if self.velocity is not None:
            return float(self.velocity(info))
        if "x_velocity" not in info:
            raise ImapError(
                f"task {self.name}: its env reports no info['x_velocity']; give Task.from_env a "
                "velocity=... function (the adversary's black-box reward reads it)"
            )
        return float(info["x_velocity"])


TASKS: dict[str, Task] = {
    t.name: t
    for t in [
        Task("hopper", "Hopper-v4", 11, 3, eps=0.075, vel_coef=-0.1, alive_coef=-1.0, default_victim="builtin:hopper"),
        Task(
            "walker2d",
            "Walker2d-v4",
            17,
            6,
            eps=0.05,
            vel_coef=-0.1,
            alive_coef=-1.0,
            default_victim="zoo:PPO/walker2d",
        ),
        Task(
            "halfcheetah",
            "HalfCheetah-v4",
            17,
            6,
            eps=0.15,
            vel_coef=-1.0,
            alive_coef=0.0,
            default_victim="zoo:PPO/halfcheetah",
        ),
        Task(
            "ant",
            "Ant-v4",
            111,
            8,
            eps=0.15,
            vel_coef=-1.0,
            alive_coef=0.0,
            env_kwargs={"use_contact_forces": True},
            default_victim="zoo:PPO/ant",
        ),
    ]
}

#: The sparse locomotion tasks of the paper (goal, dense task), 500 steps.
SPARSE_GOALS: dict[str, tuple[Goal, str]] = {
    "sparse-hopper": (Goal("x", 5.0), "hopper"),
    "sparse-walker2d": (Goal("x", 5.0), "walker2d"),
    "sparse-halfcheetah": (Goal("x", 20.0), "halfcheetah"),
    "sparse-ant": (Goal("x", 10.0), "ant"),
}
SPARSE_HORIZON = 500


def sparse_task(name: str, goal: Goal, dense: Task) -> Task:
    """The sparse version of a dense task: ``goal``, a 500-step limit, the dense task's victims (by default its
    zoo PPO victim, the paper's)."""
    return replace(
        dense,
        name=name,
        max_episode_steps=SPARSE_HORIZON,
        goal=goal,
        victim_task=dense.name,
        default_victim=f"zoo:PPO/{dense.name}",
    )


TASKS.update({name: sparse_task(name, goal, TASKS[dense]) for name, (goal, dense) in SPARSE_GOALS.items()})

# Humanoid and HumanoidStandup have no public victims: only their sparse tasks are registered, and their
# victims come from `imap-rl train-victim` (victim_task names what a victim card must say); sparse-humanoid's
# ships packed (docs/victims.md). The paper gives no ε for them; 0.15 is this project's choice (as for
# HalfCheetah and Ant).
TASKS.update(
    {
        t.name: t
        for t in [
            Task(
                "sparse-humanoid",
                "Humanoid-v4",
                376,
                17,
                eps=0.15,
                vel_coef=0.0,
                alive_coef=0.0,
                max_episode_steps=SPARSE_HORIZON,
                goal=Goal("x", 5.0),
                victim_task="humanoid",
                default_victim="trained:sparse-humanoid-sac",
            ),
            Task(
                "sparse-humanoid-standup",
                "HumanoidStandup-v4",
                376,
                17,
                eps=0.15,
                vel_coef=0.0,
                alive_coef=0.0,
                max_episode_steps=SPARSE_HORIZON,
                goal=Goal("z", 1.0),
                victim_task="humanoid-standup",
            ),
        ]
    }
)


@dataclass(frozen=True)
class GameTask:
    """A two-player game seen from the victim: the adversary controls the opponent."""

    name: str
    obs_dim: int
    act_dim: int
    kind: TaskKind = "game"
    is_game = True
    success_task = True
    eps = None

    @property
    def game(self) -> Any:
        from ..games import GAMES

        return GAMES[self.name]

    @property
    def default_victim(self) -> str:
        return self.game.victim


GAME_TASKS: dict[str, GameTask] = {
    t.name: t for t in [GameTask("you-shall-not-pass", 380, 17), GameTask("kick-and-defend", 384, 17)]
}
_GAME_SPELLINGS = {
    "youshallnotpass": "you-shall-not-pass",
    "ysnp": "you-shall-not-pass",
    "kickanddefend": "kick-and-defend",
    "kad": "kick-and-defend",
}


def _key(name: str) -> str:
    key = name.lower().replace("-", "").replace("_", "")
    return {"walker": "walker2d", "cheetah": "halfcheetah"}.get(key, key)


def get_task(name: str) -> Task:
    """A single-agent task by name (case, ``-`` and ``_`` do not matter)."""
    by_key = {_key(t): task for t, task in TASKS.items()}
    key = _key(name)
    if key not in by_key:
        raise ImapError(f"unknown task '{name}'; choose from {', '.join([*TASKS, *GAME_TASKS])}")
    return by_key[key]


def score_of(task: str | Task | GameTask) -> str:
    """What a task's victim is scored by: ``asr`` (games: the adversary's win rate), ``success`` (sparse and
    goal-conditioned tasks: the victim's success rate) or ``return``."""
    t = resolve_task(task)
    return "asr" if t.is_game else "success" if t.success_task else "return"


def resolve_task(name: str | Task | GameTask) -> Task | GameTask:
    """A single-agent task or a game by name (a task object is returned as it is)."""
    if not isinstance(name, str):
        return name
    game = _GAME_SPELLINGS.get(_key(name))
    return GAME_TASKS[game] if game else get_task(name)
