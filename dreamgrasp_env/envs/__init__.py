"""Gymnasium shelf environments."""

from dreamgrasp_env.envs.shelf_env import ShelfDeclutterEnv, ShelfEnv, TargetRetrievalEnv

__all__ = ["ShelfEnv", "ShelfDeclutterEnv", "TargetRetrievalEnv"]
