import os

# Before anything imports mujoco: headless rendering, and 2 CPU threads like CI.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
