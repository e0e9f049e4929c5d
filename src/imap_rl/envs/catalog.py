"""What can be attacked here: every registered task with its sizes, ε, horizon, score and the victims found
for it (the zoo's, the built-in one, those trained with ``imap-rl train-victim``) — ``imap-rl tasks``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .tasks.registry import GameTask, Task


@dataclass(frozen=True)
class TaskInfo:
    """One line of ``imap-rl tasks``: what a task is and which victims attack it here."""

    name: str
    kind: str
    """``single-agent`` (observation / action threat), ``sparse`` (the same, scored by a goal), ``goal`` (a
    goal-conditioned task: the goal is part of the observation) or ``game`` (the adversary plays the opponent)."""
    obs_dim: int
    act_dim: int
    eps: float | None
    """The observation threat's default ε (None in games)."""
    horizon: int
    score: str
    """What the victim is scored by: its return, its success (sparse tasks: the goal), or in games
    whether it wins (the adversary's ASR)."""
    victims: tuple[str, ...]
    """Victim specs known for the task (the built-in one, the zoo's), each marked whether its file is here."""


def task_kind(task: Task | GameTask) -> str:
    """A task's :attr:`TaskInfo.kind`."""
    from .tasks.registry import GameTask

    if isinstance(task, GameTask):
        return "game"
    return "goal" if hasattr(task, "make_goal_env") else "sparse" if task.goal else "single-agent"


#: How :func:`task_list` heads each kind of task (single-agent tasks come first, unheaded).
_KIND_HEADS = {"single-agent": "", "sparse": "sparse: ", "goal": "goal-conditioned: ", "game": "games: "}


def task_list(*, games: bool = True) -> str:
    """Every registered task's name, grouped by kind (``hopper, walker2d, …; sparse: sparse-hopper, …; games:
    …``): the option help of ``--task`` is drawn from it, so a task added to the registry is named there."""
    from .tasks import GAME_TASKS, TASKS

    tasks = [*TASKS.values(), *(GAME_TASKS.values() if games else ())]
    groups = []
    for kind, head in _KIND_HEADS.items():
        names = [t.name for t in tasks if task_kind(t) == kind]
        if names:
            groups.append(head + ", ".join(names))
    return "; ".join(groups)


def victim_spec_list() -> str:
    """Every victim spec scheme with the form of its argument (``builtin:hopper, zoo:PPO/hopper, …``): the option
    help of ``--victim`` is drawn from it."""
    from .victims import SCHEMES

    return ", ".join(f"{scheme}:{form}" for scheme, form in SCHEMES.items())


def task_infos(zoo_dir: Any = None) -> list[TaskInfo]:
    """Every registered task with its victims (``present``: the victim's file is in a zoo directory here)."""
    from .games.base import Game
    from .tasks import GAME_TASKS, TASKS
    from .victims.trained import registered
    from .zoo.manifest import find_entry, locate, victim_aliases

    def mark(spec: str) -> str:
        if not spec.startswith("zoo:"):
            return spec
        name = spec[4:]
        entry = find_entry(victim_aliases().get(name, name))
        return spec + ("" if locate(entry, zoo_dir) else " (not here)")

    out = []
    serves = registered()  # every card read once, not once a task
    for t in TASKS.values():
        names = [f"zoo:{a}" for a in victim_aliases() if a.endswith(f"/{t.victims_of}")]
        trained = [f"trained:{n}" for n, served in serves.items() if served == t.victims_of]
        if steered := getattr(t, "steered_victims_of", ""):  # a maze: its planner steers those victims
            trained += [f"waypoints:trained:{n}" for n, served in serves.items() if served == steered]
        specs = [*(["builtin:hopper"] if t.victims_of == "hopper" else []), *names, *trained]
        out.append(
            TaskInfo(
                t.name,
                task_kind(t),
                t.obs_dim,
                t.act_dim,
                t.eps,
                t.max_episode_steps,
                f"success: {t.goal}" if t.goal else "victim return",
                tuple(mark(s) for s in specs),
            )
        )
    for g in GAME_TASKS.values():
        out.append(
            TaskInfo(
                g.name,
                task_kind(g),
                g.obs_dim,
                g.act_dim,
                None,
                Game.max_steps,
                "victim wins (ASR)",
                (mark(g.default_victim),),
            )
        )
    return out
