"""The shelf compartment in front of the robot: boxes in the world frame, a trimesh mesh, PyBullet bodies."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from dreamgrasp_env.sim.bullet import BodyKind, BulletSim


@dataclass(frozen=True)
class ShelfConfig:
    """Sizes of one open-front compartment (metres), after the T2SQNet / Search-for-Grasp shelf.

    The compartment's inner box spans x in [front_x, front_x + inner_depth] (x points away from the
    robot), y in [-inner_width/2, inner_width/2] + center_y, z in [board_z, board_z + inner_height].
    """

    inner_width: float = 0.77
    inner_depth: float = 0.37
    inner_height: float = 0.38
    front_x: float = 0.48  # open front 0.48 m from the base (docs/envs.md: the shelf, Panda reach)
    center_y: float = 0.0
    board_z: float = 0.16  # top surface of the board the objects stand on
    thickness: float = 0.02
    color: tuple[float, float, float, float] = (0.72, 0.58, 0.42, 1.0)

    def __post_init__(self) -> None:
        for name in ("inner_width", "inner_depth", "inner_height", "thickness"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ShelfConfig.{name} must be positive")


@dataclass(frozen=True)
class ShelfBox:
    """One part of the shelf as an axis-aligned box in the world frame."""

    name: str
    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]

    def mesh(self) -> trimesh.Trimesh:
        box = trimesh.creation.box(extents=2.0 * np.asarray(self.half_extents))
        box.apply_translation(self.center)
        return box


@dataclass(frozen=True)
class ShelfGeometry:
    """What an agent knows of the shelf: its boxes (world frame) and the compartment's inner bounds.

    `Shelf.as_dict()` publishes it in `info["shelf"]`; `ShelfGeometry.from_dict` reads it back.
    """

    boxes: tuple[ShelfBox, ...]
    interior_bounds: np.ndarray  # [[xmin, ymin, zmin], [xmax, ymax, zmax]]

    @classmethod
    def from_dict(cls, d: dict) -> ShelfGeometry:
        try:
            boxes = [ShelfBox(name, tuple(b["center"]), tuple(b["half_extents"])) for name, b in d["boxes"].items()]
            if "side_table" in d:
                t = d["side_table"]
                boxes.append(ShelfBox("side_table", tuple(t["center"]), tuple(t["half_extents"])))
            bounds = np.asarray(d["interior_bounds"], dtype=float)
        except (KeyError, TypeError) as err:
            raise ValueError(
                f"shelf geometry needs 'boxes' and 'interior_bounds' (as in info['shelf']): {err}"
            ) from err
        if bounds.shape != (2, 3):
            raise ValueError(f"interior_bounds must be [[x,y,z],[x,y,z]], got shape {bounds.shape}")
        return cls(tuple(boxes), bounds)

    def mesh(self) -> trimesh.Trimesh:
        return trimesh.util.concatenate([b.mesh() for b in self.boxes])


class Shelf:
    """Shelf geometry, published to agents as boxes and as one mesh (the paper assumes it is known)."""

    def __init__(self, config: ShelfConfig | None = None) -> None:
        self.config = config or ShelfConfig()
        self.boxes = self._make_boxes()
        self.body_ids: dict[int, str] = {}

    def _make_boxes(self) -> list[ShelfBox]:
        c = self.config
        t = c.thickness
        x0, x1 = c.front_x, c.front_x + c.inner_depth
        y0, y1 = c.center_y - c.inner_width / 2, c.center_y + c.inner_width / 2
        z0, z1 = c.board_z, c.board_z + c.inner_height
        xm, ym, zm = (x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2
        hx, hy, hz = (x1 - x0) / 2, (y1 - y0) / 2 + t, (z1 - z0) / 2
        return [
            # The board stands on two legs down to the floor so the shelf looks grounded.
            ShelfBox("board", (xm, ym, z0 - t / 2), (hx, hy, t / 2)),
            ShelfBox("top", (xm, ym, z1 + t / 2), (hx, hy, t / 2)),
            ShelfBox("back", (x1 + t / 2, ym, zm), (t / 2, hy, hz + t)),
            ShelfBox("left", (xm, y1 + t / 2, zm), (hx, t / 2, hz)),
            ShelfBox("right", (xm, y0 - t / 2, zm), (hx, t / 2, hz)),
            ShelfBox("base", (xm, ym, (z0 - t) / 2), (hx, hy, (z0 - t) / 2)),
        ]

    @property
    def interior_bounds(self) -> np.ndarray:
        """[[xmin, ymin, zmin], [xmax, ymax, zmax]] of the free inner space."""
        c = self.config
        return np.array(
            [
                [c.front_x, c.center_y - c.inner_width / 2, c.board_z],
                [c.front_x + c.inner_depth, c.center_y + c.inner_width / 2, c.board_z + c.inner_height],
            ]
        )

    def mesh(self) -> trimesh.Trimesh:
        """All parts as one mesh in the world frame."""
        return trimesh.util.concatenate([b.mesh() for b in self.boxes])

    def contains(self, point: np.ndarray, margin: float = 0.0) -> bool:
        """True when a point lies inside the compartment's inner box (shrunk by `margin`)."""
        lo, hi = self.interior_bounds
        p = np.asarray(point)
        return bool(np.all(p >= lo + margin) and np.all(p <= hi - margin))

    def as_dict(self) -> dict:
        """Geometry as plain data for `info` (boxes and inner bounds, world frame)."""
        return {
            "boxes": {b.name: {"center": list(b.center), "half_extents": list(b.half_extents)} for b in self.boxes},
            "interior_bounds": self.interior_bounds.tolist(),
        }

    def build(self, sim: BulletSim) -> dict[int, str]:
        """Create one static body per part, registered as `BodyKind.SHELF`; returns body id -> part name."""
        client = sim.client
        self.body_ids = {}
        for box in self.boxes:
            col = client.createCollisionShape(client.GEOM_BOX, halfExtents=box.half_extents)
            vis = client.createVisualShape(client.GEOM_BOX, halfExtents=box.half_extents, rgbaColor=self.config.color)
            body = client.createMultiBody(0.0, col, vis, basePosition=box.center)
            client.changeDynamics(body, -1, lateralFriction=0.6)
            sim.register(f"shelf/{box.name}", body, BodyKind.SHELF)
            self.body_ids[body] = f"shelf/{box.name}"
        return self.body_ids
