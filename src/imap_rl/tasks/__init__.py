"""Task registry: environment factory, ε, black-box surrogate reward, forward velocity; games."""
from .registry import GAME_TASKS, TASKS, GameTask, Task, get_task, resolve_task

__all__ = ["GAME_TASKS", "TASKS", "GameTask", "Task", "get_task", "resolve_task"]
