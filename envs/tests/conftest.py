import os

# Headless rendering (Mesa llvmpipe on CPU machines); set before dm_control loads.
os.environ.setdefault("MUJOCO_GL", "egl")
