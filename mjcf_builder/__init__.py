"""PyMJCF models of the robots, their connections and the arena (no torch, no optuna)."""

from mjcf_builder.scene import NAMES, Scene, build_scene, compile_model

__all__ = ["NAMES", "Scene", "build_scene", "compile_model"]
