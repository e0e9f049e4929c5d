"""imap-rl: black-box adversarial policies (IMAP, DSN 2024) on Gymnasium and MuJoCo."""

__version__ = "0.1.0"

#: The public Python API, imported on first use (``import imap_rl`` stays light for the CLI):
#: ``from imap_rl import attack, AttackConfig, load_victim``.
_API = {
    "attack": "attack",
    "AttackResult": "attack",
    "Summary": "attack",
    "AttackConfig": "algo.config",
    "PPOConfig": "algo.ppo",
    "BonusConfig": "algo.bonuses",
    "evaluate": "evaluate",
    "EvaluateConfig": "evaluate",
    "Victim": "envs.victims",
    "load_victim": "envs.victims",
    "Task": "envs.tasks",
    "StudySpec": "studies.spec",
    "run_study": "studies.study",
    "report": "studies.report",
}
__all__ = [*_API, "__version__"]


def __getattr__(name: str):  # PEP 562: lazy public API
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(f".{_API[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'imap_rl' has no attribute {name!r}")
