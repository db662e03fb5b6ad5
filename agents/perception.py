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


class ReconPerception:
    """Two RGB views -> `recon.reconstruct` -> one mesh and hull per instance (the DreamGrasp interface).

    The observation's masks and the env's labels are recon's input (as the paper does in
    simulation); the shelf's inner space is the workspace. Instances recon could not separate or
    lost are listed in `SceneEstimate.lost`, never silently dropped. The last reconstruction is
    kept in `last` (timings, backend, Gaussians) for logs and pictures.
    """

    def __init__(self, preset: str = "cgc", overrides: dict | None = None, progress: bool = False) -> None:
        from recon.config import load_preset

        self.config = load_preset(preset, overrides)  # fails now, with the list of presets, if unknown
        self.name = f"recon:{self.config.name}"
        self.progress = progress
        self.last = None

    def perceive(self, obs: dict, info: dict) -> SceneEstimate:
        from recon import reconstruct

        if "masks" not in obs:
            raise ValueError("ReconPerception needs instance masks in the observation (obs_mode='rgb+masks')")
        lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)
        views = {"rgb": obs["rgb"], "masks": obs["masks"], "K": obs["intrinsic_cv"], "cam2world": obs["cam2world"]}
        present = sorted(set(np.unique(obs["masks"]).tolist()) - {0})
        labels = {i: info["labels"].get(i, "object") for i in present}
        result = reconstruct(views, labels, (lower, upper), self.config, progress=self.progress)
        self.last = result
        instances, lost = {}, []
        for inst in result.instances:
            if inst.lost or inst.id not in labels:
                lost.append(inst.id)
                continue
            instances[inst.id] = InstanceEstimate(inst.id, inst.label, inst.mesh, inst.hull)
        lost += [i for i in present if i not in instances and i not in lost]
        return SceneEstimate(instances, source=self.name, lost=sorted(lost))
