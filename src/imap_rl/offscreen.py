"""Importing this module makes MuJoCo render offscreen with EGL when there is no display.

MuJoCo picks its OpenGL backend when it is first imported (``MUJOCO_GL``). The ``imap-rl`` command imports
this module first, so that ``imap-rl render`` and the report's videos work on a headless machine; the
library itself sets no environment variable (a library user without a display sets ``MUJOCO_GL=egl``
before importing mujoco, or imports this module first). A value already set is kept.
"""

import os

if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
