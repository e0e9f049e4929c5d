"""Task registry: environment factory, ε, black-box surrogate reward, forward velocity; sparse and
goal-conditioned tasks; games."""

from . import waypoints
from .goals import GOAL_TASKS, GoalTask
from .registry import (
    GAME_TASKS,
    TASKS,
    GameTask,
    Goal,
    Task,
    TaskKind,
    get_task,
    resolve_task,
    score_of,
)

TASKS.update(GOAL_TASKS)
waypoints.register()
TASKS[waypoints.ANT_WAYPOINTS.name] = waypoints.ANT_WAYPOINTS  # the ant maze victims are built from

__all__ = [
    "GAME_TASKS",
    "GOAL_TASKS",
    "TASKS",
    "GameTask",
    "Goal",
    "GoalTask",
    "Task",
    "TaskKind",
    "get_task",
    "resolve_task",
    "score_of",
]
