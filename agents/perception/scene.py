"""The perception hand-off: what the planners see of a scene (instances with world-frame geometry)."""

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
    seen_faces: np.ndarray | None = None  # [F] bool per mesh face: some view saw it (None: all known, the oracle)
    seen_fraction: float = 1.0  # share of the mesh's area the views saw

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
class LostInstance:
    """An object perception knows is there but could not give usable geometry for, and why."""

    instance_id: int
    reason: str
    region: trimesh.Trimesh | None = None  # a box where it may be: the planners keep out of it

    @property
    def kind(self) -> str:
        """The kind of loss: the reason's words before a colon ("flat" of "flat: extents [0.1, 0.0] m")."""
        return self.reason.partition(":")[0].strip()


@dataclass
class SceneEstimate:
    """What the planners see: instances by id (ids as in the observation's masks) and the ones perception lost."""

    instances: dict[int, InstanceEstimate]
    source: str
    lost_instances: dict[int, LostInstance] = field(default_factory=dict)

    @property
    def lost_ids(self) -> list[int]:
        return sorted(self.lost_instances)

    def checked(self) -> SceneEstimate:
        """The scene with every instance whose geometry cannot be planned with (empty, non-finite, flat) moved
        to `lost_instances` with the reason, and the rest repaired (degenerate faces dropped, hull rebuilt)."""
        from agents.perception.geometry import checked_instance

        instances, lost = {}, dict(self.lost_instances)
        for i, inst in self.instances.items():
            good, why, region = checked_instance(inst)
            if good is None:
                lost[i] = LostInstance(i, why, region)
            else:
                instances[i] = good
        return replace(self, instances=instances, lost_instances=lost)

    def renamed(self, names: dict[int, int]) -> SceneEstimate:
        """The scene with instance i called names.get(i, i), in the same order (the planners' draws follow it)."""
        instances = {names.get(i, i): replace(v, instance_id=names.get(i, i)) for i, v in self.instances.items()}
        lost = {names.get(i, i): replace(v, instance_id=names.get(i, i)) for i, v in self.lost_instances.items()}
        return replace(self, instances=instances, lost_instances=lost)

    def without(self, instance_id: int) -> SceneEstimate:
        return replace(self, instances={i: v for i, v in self.instances.items() if i != instance_id})

    def moved(self, instance_id: int, T: np.ndarray) -> SceneEstimate:
        """The scene after rigidly moving one instance by the world transform T (pick-and-place dynamics)."""
        inst = dict(self.instances)
        inst[instance_id] = inst[instance_id].transformed(T)
        return replace(self, instances=inst)


class Perception(Protocol):
    """Observation -> SceneEstimate; `name` goes into every log."""

    name: str

    def perceive(self, obs: dict, info: dict) -> SceneEstimate: ...
