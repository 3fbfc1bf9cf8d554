"""Simulated wiping world: scene, impedance controller, friction, dirt, oracle, env, scripted expert.

MuJoCo picks its GL backend when it is first imported, so the headless EGL backend is chosen here,
before any submodule imports mujoco (set ``MUJOCO_GL`` yourself to override).
"""

import os

if not os.environ.get("MUJOCO_GL"):  # unset or empty
    os.environ["MUJOCO_GL"] = "egl"
