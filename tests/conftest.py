import os

# Headless rendering and a bounded thread count, so tests behave the same on a laptop and in CI.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "2")
