"""imap-rl: black-box adversarial policies (IMAP, DSN 2024) on Gymnasium and MuJoCo."""
import os as _os

# MuJoCo picks its OpenGL backend when first imported; without a display, render offscreen with EGL.
if not _os.environ.get("DISPLAY"):
    _os.environ.setdefault("MUJOCO_GL", "egl")

# One BLAS thread for numpy's and faiss's OpenBLAS (read when the libraries load, so set before
# numpy is imported): their matrices here are small (victim networks on a batch of environments),
# and with torch loaded, OpenBLAS threads competing with the simulation threads made one 64 × 380
# game-victim forward pass take 16 ms instead of 0.07 ms; faiss's own threads spinning beside the
# background kNN search slowed a Hopper PC update from 1.31 to 1.75 s (docs/performance.md). A
# user who imports numpy before imap_rl, or sets the variable, keeps their own setting.
_os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

__version__ = "0.1.0"

#: The public Python API, imported on first use (``import imap_rl`` stays light for the CLI):
#: ``from imap_rl import attack, AttackConfig, load_victim``.
_API = {
    "attack": "attack", "AttackResult": "attack", "Summary": "attack",
    "AttackConfig": "trainer", "PPOConfig": "ppo", "BonusConfig": "bonuses",
    "evaluate": "evaluate", "EvaluateConfig": "evaluate",
    "Victim": "victims", "load_victim": "victims", "Task": "tasks",
    "StudySpec": "study", "run_study": "study", "report": "report",
}
__all__ = [*_API, "__version__"]


def __getattr__(name: str):  # PEP 562: lazy public API
    if name in _API:
        import importlib

        value = getattr(importlib.import_module(f".{_API[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'imap_rl' has no attribute {name!r}")
