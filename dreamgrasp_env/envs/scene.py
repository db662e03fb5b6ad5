"""Scene sampling: N library objects stood upright with random yaw on the shelf board, settled by physics.

A draw that ends with an object off the board, tipped over, interpenetrating another or still
moving is rejected, and the sampler tries the next draw of the same generator, so a seed always
yields the same accepted scene.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dreamgrasp_env.objects.collision import pieces_obj_file, textured_obj_file, visual_obj_file
from dreamgrasp_env.objects.library import ObjectAsset, ObjectLibrary
from dreamgrasp_env.sim.shelf import Shelf
from dreamgrasp_env.utils.transforms import quat_to_matrix, yaw_quat

SETTLE_STEPS = 240
WALL_MARGIN = 0.012  # front and back
SIDE_MARGIN = 0.06  # side walls: leaves the 0.21 m wide hand room to reach objects at the sides
GAP = 0.008  # the smallest footprint gap a draw may leave (retrieval screens check FINGER_ROOM after moving them)
FINGER_ROOM = 0.02  # footprint gap that lets a finger (1.9 cm wide at its tip) in between two objects
LYING_ROLLING_FRICTION = 0.02  # an object on its side (hard split) stays where it was put, as on a shelf liner


@dataclass
class PlacedObject:
    """One object in the simulation: its instance id (1..N, as in the masks), asset and body."""

    instance_id: int
    asset: ObjectAsset
    body: int
    color: tuple[float, float, float, float]

    @property
    def label(self) -> str:
        return self.asset.spec.label


@dataclass
class Placement:
    """Where one object goes before settling: xy on the board and yaw."""

    name: str
    xy: np.ndarray
    yaw: float


class SceneRejected(RuntimeError):
    """A draw that failed the stability checks."""


def random_color(rng: np.random.Generator) -> tuple[float, float, float, float]:
    """A saturated colour, so instances stand apart from the wooden shelf in RGB."""
    import colorsys

    r, g, b = colorsys.hsv_to_rgb(rng.uniform(0, 1), rng.uniform(0.55, 0.95), rng.uniform(0.55, 0.95))
    return (float(r), float(g), float(b), 1.0)


def spawn_object(
    client, asset: ObjectAsset, position: np.ndarray, quat: np.ndarray, color, texture: Path | None = None
) -> int:
    """Create a dynamic body from the asset's mesh (visual) and convex pieces (collision).

    Both shapes come from cached OBJ files: visual shapes made from vertex lists stay in PyBullet's
    memory after `resetSimulation`, so an env that rebuilds its world every reset would grow. With a
    `texture` (a PNG) the visual mesh carries texture coordinates and the texture replaces the colour.
    """
    lying = not np.allclose(asset.rest, np.eye(3))
    vis = client.createVisualShape(
        client.GEOM_MESH,
        fileName=str(visual_obj_file(asset.mesh) if texture is None else textured_obj_file(asset.mesh, asset.rest)),
        rgbaColor=color if texture is None else (1.0, 1.0, 1.0, 1.0),
        specularColor=[0.3, 0.3, 0.3],
    )
    col = client.createCollisionShape(client.GEOM_MESH, fileName=str(pieces_obj_file(asset.collision_pieces)))
    body = client.createMultiBody(
        baseMass=asset.mass,
        baseCollisionShapeIndex=col,
        baseVisualShapeIndex=vis,
        basePosition=list(map(float, position)),
        baseOrientation=list(map(float, quat)),
    )
    rolling = LYING_ROLLING_FRICTION if lying else 0.0005
    client.changeDynamics(body, -1, lateralFriction=0.9, spinningFriction=0.002, rollingFriction=rolling)
    if texture is not None:
        client.changeVisualShape(body, -1, textureUniqueId=client.loadTexture(str(texture)))
    return body


def sample_placements(
    rng: np.random.Generator,
    assets: list[ObjectAsset],
    shelf: Shelf,
    x_ranges: list[tuple[float, float]] | None = None,
    tries: int = 200,
    gap: float = GAP,
) -> list[Placement] | None:
    """Footprint circles on the board at least `gap` apart (rejection sampling); None when they do not fit.

    `x_ranges` optionally restricts each object's depth range (fractions 0 = front, 1 = back).
    """
    lo, hi = shelf.interior_bounds
    placed: list[tuple[np.ndarray, float]] = []
    out = []
    for i, asset in enumerate(assets):
        r = asset.footprint_radius
        fx = x_ranges[i] if x_ranges is not None else (0.0, 1.0)
        x_lo = lo[0] + r + WALL_MARGIN + fx[0] * (hi[0] - lo[0] - 2 * (r + WALL_MARGIN))
        x_hi = lo[0] + r + WALL_MARGIN + fx[1] * (hi[0] - lo[0] - 2 * (r + WALL_MARGIN))
        for _ in range(tries):
            xy = np.array([rng.uniform(x_lo, x_hi), rng.uniform(lo[1] + r + SIDE_MARGIN, hi[1] - r - SIDE_MARGIN)])
            if all(np.linalg.norm(xy - q) > r + rq + gap for q, rq in placed):
                break
        else:
            return None
        placed.append((xy, r))
        out.append(Placement(asset.spec.name, xy, float(rng.uniform(-np.pi, np.pi))))
    return out


def build_scene(
    client,
    shelf: Shelf,
    assets: list[ObjectAsset],
    placements: list[Placement],
    rng: np.random.Generator,
    textures: list[Path] | None = None,
) -> list[PlacedObject]:
    """Spawn objects just above the board and let them settle; raises SceneRejected on a bad result."""
    board = shelf.interior_bounds[0, 2]
    objects = []
    for i, (asset, pl) in enumerate(zip(assets, placements, strict=True)):
        pos = np.array([pl.xy[0], pl.xy[1], board + asset.bottom_offset + 0.003])
        texture = textures[i] if textures is not None else None
        body = spawn_object(client, asset, pos, yaw_quat(pl.yaw), random_color(rng), texture)
        objects.append(PlacedObject(i + 1, asset, body, tuple(client.getVisualShapeData(body)[0][7])))
    for _ in range(SETTLE_STEPS):
        client.stepSimulation()
    check_settled(client, shelf, objects)
    return objects


def check_settled(client, shelf: Shelf, objects: list[PlacedObject]) -> None:
    """Reject scenes with objects off the board, tipped, moving or interpenetrating."""
    for obj in objects:
        pos, quat = client.getBasePositionAndOrientation(obj.body)
        lin, ang = client.getBaseVelocity(obj.body)
        up = quat_to_matrix(quat)[:, 2]
        if not shelf.contains(np.asarray(pos), margin=-0.005) or pos[2] < shelf.interior_bounds[0, 2]:
            raise SceneRejected(f"{obj.asset.spec.name} left the shelf")
        if up[2] < np.cos(np.deg2rad(10.0)):
            raise SceneRejected(f"{obj.asset.spec.name} tipped over")
        if np.linalg.norm(lin) > 0.02 or np.linalg.norm(ang) > 0.2:
            raise SceneRejected(f"{obj.asset.spec.name} is still moving")
    for i, a in enumerate(objects):
        for b in objects[i + 1 :]:
            pts = client.getClosestPoints(a.body, b.body, distance=0.0)
            if any(p[8] < -0.003 for p in pts):
                raise SceneRejected(f"{a.asset.spec.name} and {b.asset.spec.name} interpenetrate")


def choose_instances(rng: np.random.Generator, library: ObjectLibrary, pool: list[str], n: int) -> list[ObjectAsset]:
    """N distinct instances from the pool."""
    idx = rng.choice(len(pool), size=n, replace=False)
    return [library.asset(pool[int(i)]) for i in idx]
