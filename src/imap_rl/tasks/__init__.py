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
    get_task,
    resolve_task,
    score_of,
)

TASKS.update(GOAL_TASKS)
waypoints.register()
#: The waypoint-following ant that maze victims are built from (:mod:`.waypoints`); scored by its return.
TASKS["ant-waypoints"] = Task(
    "ant-waypoints", "imap-rl/AntWaypoints-v0", 107, 8, eps=0.1, vel_coef=0.0, alive_coef=0.0, max_episode_steps=1000
)

__all__ = [
    "GAME_TASKS",
    "GOAL_TASKS",
    "TASKS",
    "GameTask",
    "Goal",
    "GoalTask",
    "Task",
    "get_task",
    "resolve_task",
    "score_of",
]
