"""Task registry: environment factory, ε, black-box surrogate reward, forward velocity; games."""

from .registry import GAME_TASKS, TASKS, GameTask, Goal, Task, TaskInfo, get_task, resolve_task, task_infos

__all__ = ["GAME_TASKS", "TASKS", "GameTask", "Goal", "Task", "TaskInfo", "get_task", "resolve_task", "task_infos"]
