"""SpaceDex: language-conditioned dexterous grasping in tiered workspaces."""

import os as _os

# MuJoCo picks its GL back-end when it is first imported: default to headless EGL (set
# MUJOCO_GL=osmesa for the software fallback, or glfw for an on-screen viewer).
_os.environ.setdefault("MUJOCO_GL", "egl")
if _os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])

__version__ = "0.1.0"
