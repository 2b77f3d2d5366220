"""kstar: a reference implementation of KStar Diffuser (CVPR 2025)."""

import os

# MuJoCo picks its OpenGL backend when it is first imported: default to headless EGL (software
# rendering works without a display); an explicit MUJOCO_GL wins.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
