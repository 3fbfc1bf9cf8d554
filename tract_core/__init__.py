"""tract: TRACT (Temporally Routed Action Chunks with Chronological Phase Authority) in simulation."""

import os

# MuJoCo picks its OpenGL backend when it is first imported (mink imports it too), and only EGL
# renders offscreen on these headless machines (docs/task.md). Set it before any import of mujoco.
if not os.environ.get("MUJOCO_GL"):  # unset or empty (as on the CI machines)
    os.environ["MUJOCO_GL"] = "egl"

__version__ = "0.1.0"
