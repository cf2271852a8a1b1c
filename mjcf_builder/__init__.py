"""PyMJCF models of the robots, their connections and the arena (no torch, no optuna)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")  # dm_control reads it on import; no screen here

from mjcf_builder.scene import NAMES, Scene, build_scene, compile_model

__all__ = ["NAMES", "Scene", "build_scene", "compile_model"]
