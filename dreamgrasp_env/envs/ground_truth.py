"""Ground truth for oracle agents and metrics, kept apart from the observation a real robot would get.

Renders depth and instance masks of the objects alone (shelf and robot hidden) from any camera,
in a private PyBullet client that holds only the objects' visual meshes at their current poses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from dreamgrasp_env.sim.bullet import BulletSim
from dreamgrasp_env.sim.camera import CameraConfig, render
from dreamgrasp_env.utils.transforms import pose_to_matrix


@dataclass
class InstanceTruth:
    """One object as the simulator knows it (world frame)."""

    instance_id: int
    label: str
    name: str  # library instance, e.g. "bottle/03"
    pose: np.ndarray  # [4,4] object frame -> world
    mesh_local: trimesh.Trimesh
    collision_pieces: list[np.ndarray] | None = None  # the simulator's convex pieces, object frame

    @property
    def collision_mesh(self) -> trimesh.Trimesh:
        """What the simulator collides with: the convex pieces' hulls (world frame), or the mesh."""
        if not self.collision_pieces:
            return self.mesh
        m = trimesh.util.concatenate([trimesh.convex.convex_hull(p) for p in self.collision_pieces])
        m.apply_transform(self.pose)
        return m

    @property
    def mesh(self) -> trimesh.Trimesh:
        """The mesh in the world frame (a fresh copy)."""
        m = self.mesh_local.copy()
        m.apply_transform(self.pose)
        return m


@dataclass
class GroundTruthViews:
    depth: np.ndarray  # [V,H,W] float32 metres, 0 where no object
    masks: np.ndarray  # [V,H,W] int32 instance ids, 0 background


class GroundTruth:
    """A snapshot of the objects in the shelf, with a renderer for depth and masks from any camera."""

    def __init__(self, instances: dict[int, InstanceTruth]) -> None:
        self.instances = instances

    def meshes(self) -> dict[int, trimesh.Trimesh]:
        return {i: inst.mesh for i, inst in self.instances.items()}

    def render(self, cameras: list[CameraConfig], instance_ids: list[int] | None = None) -> GroundTruthViews:
        """Depth and instance masks of the chosen instances (all by default), objects only."""
        ids = list(self.instances) if instance_ids is None else list(instance_ids)
        unknown = set(ids) - set(self.instances)
        if unknown:
            raise KeyError(f"unknown instance ids {sorted(unknown)}; known: {sorted(self.instances)}")
        return render_meshes({i: self.instances[i].mesh for i in ids}, cameras)


def render_meshes(meshes: dict[int, trimesh.Trimesh], cameras: list[CameraConfig]) -> GroundTruthViews:
    """Depth and instance masks of world-frame meshes (id -> mesh) alone, with the env's renderer.

    The same path renders the simulator's ground truth and any predicted meshes, so metrics compare
    like with like.
    """
    sim = BulletSim()
    try:
        c = sim.client
        body_to_id = {}
        for i, m in meshes.items():
            if m is None or len(m.faces) == 0:
                continue
            vis = c.createVisualShape(c.GEOM_MESH, vertices=m.vertices.tolist(), indices=m.faces.reshape(-1).tolist())
            body_to_id[c.createMultiBody(0.0, -1, vis)] = i
        depths, masks = [], []
        for cam in cameras:
            img = render(c, cam)
            mask = np.zeros(img.body_ids.shape, dtype=np.int32)
            for body, i in body_to_id.items():
                mask[img.body_ids == body] = i
            depths.append(np.where(mask > 0, img.depth, 0.0).astype(np.float32))
            masks.append(mask)
        return GroundTruthViews(np.stack(depths), np.stack(masks))
    finally:
        sim.close()


def instance_truth(
    client, body: int, instance_id: int, label: str, name: str, mesh_local, pieces=None
) -> InstanceTruth:
    pos, quat = client.getBasePositionAndOrientation(body)
    return InstanceTruth(instance_id, label, name, pose_to_matrix(np.array(pos), np.array(quat)), mesh_local, pieces)
