"""kstar: a reference implementation of KStar Diffuser (CVPR 2025)."""

__version__ = "0.1.0"
