import os

# Before anything imports mujoco: headless rendering.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

if os.environ.get("PYTEST_XDIST_WORKER"):
    # `make test` runs one pytest-xdist worker per core: one torch thread each, so they do not
    # fight over the cores.
    import torch

    torch.set_num_threads(1)
