"""Perception: observation -> SceneEstimate (instances with world-frame meshes and convex hulls).

`OraclePerception` reads the simulator's ground truth through the env's oracle interface
(`env.unwrapped.ground_truth()`); reconstruction-based perception plugs into the same protocol.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Protocol

import numpy as np
import trimesh


@dataclass
class InstanceEstimate:
    """One perceived object, world frame."""

    instance_id: int
    label: str
    mesh: trimesh.Trimesh
    hull: trimesh.Trimesh
    collision_mesh: trimesh.Trimesh | None = None  # what the fingers must not touch on the way in, if known

    def transformed(self, T: np.ndarray) -> InstanceEstimate:
        mesh, hull = self.mesh.copy(), self.hull.copy()
        mesh.apply_transform(T)
        hull.apply_transform(T)
        col = None
        if self.collision_mesh is not None:
            col = self.collision_mesh.copy()
            col.apply_transform(T)
        return replace(self, mesh=mesh, hull=hull, collision_mesh=col)


@dataclass
class SceneEstimate:
    """What the planners see: instances by id (ids as in the observation's masks) and what was lost."""

    instances: dict[int, InstanceEstimate]
    source: str
    lost: list[int] = field(default_factory=list)  # ids in the masks that perception could not produce

    def without(self, instance_id: int) -> SceneEstimate:
        return replace(self, instances={i: v for i, v in self.instances.items() if i != instance_id})

    def moved(self, instance_id: int, T: np.ndarray) -> SceneEstimate:
        """The scene after rigidly moving one instance by the world transform T (pick-and-place dynamics)."""
        inst = dict(self.instances)
        inst[instance_id] = inst[instance_id].transformed(T)
        return replace(self, instances=inst)


class Perception(Protocol):
    name: str

    def perceive(self, obs: dict, info: dict) -> SceneEstimate: ...


class OraclePerception:
    """Ground-truth meshes from the simulator: the upper bound every other perception is compared to.

    Grasps are sampled on the visual mesh; the fingers' clearance is checked against the
    simulator's collision pieces (which fill shallow concavities), as a real oracle would know them.
    """

    name = "oracle"

    def __init__(self, env) -> None:
        self.env = env.unwrapped

    def perceive(self, obs: dict, info: dict) -> SceneEstimate:
        gt = self.env.ground_truth()
        instances = {i: InstanceEstimate(i, t.label, t.mesh, t.mesh.convex_hull) for i, t in gt.instances.items()}
        return SceneEstimate(instances, source=self.name)
