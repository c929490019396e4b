"""The defaults of TUR's settings that command lines show, in a module that imports
nothing (so that ``--help`` does not load NumPy or open3d to print them)."""

from __future__ import annotations

REGISTRATION_MODE = "global"  # MultiviewConfig.mode: "global" | "pairwise"
VOXEL_SIZE_M = 0.0005  # UnionConfig.voxel_size_m: per-view voxel filter
