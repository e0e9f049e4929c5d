"""Task registry: environment factory, ε, black-box surrogate reward, forward velocity."""
from .registry import TASKS, Task, get_task

__all__ = ["TASKS", "Task", "get_task"]
