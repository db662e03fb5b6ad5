"""The bin beside the robot that declutter and `CARRY_OUT` drop objects into.

The arm's home pose turns the hand to the robot's right (-y), behind the front cameras; the bin's opening
lies under the hand there, found from the Panda's forward kinematics at `HOME_Q`, so that an object
released at home falls into it. One static body of five boxes (a floor and four thin walls, kind
`BodyKind.FIXTURE`) standing on the floor: a low tray, because the moves between home and the shelf swing
the forearm and a carried object low over that spot (docs/envs.md#the-bin-and-the-side-table), and no table
fits under it. The bin changes no plan and no outcome, and it is in neither observation camera's view.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from dreamgrasp_env.sim.bullet import BodyKind, BulletSim
from dreamgrasp_env.sim.shelf import ShelfBox

BIN_COLOR = (0.22, 0.42, 0.62, 1.0)  # a plain blue plastic bin


@lru_cache(maxsize=1)
def hand_at_home() -> tuple[float, float, float]:
    """World position of `panda_grasptarget` at `HOME_Q`, from FK on a throwaway kinematic Panda."""
    from dreamgrasp_env.sim.kinematics import PandaKinematics
    from dreamgrasp_env.sim.panda import HOME_Q

    kin = PandaKinematics()
    try:
        return tuple(float(v) for v in kin.fk(HOME_Q)[0])
    finally:
        kin.close()


@dataclass(frozen=True)
class BinConfig:
    """Sizes (metres) of the bin; the opening is centred `offset` from under the hand at home.

    The opening (inner 0.40 x 0.40 m) takes the library's longest object (the 26 cm `wine_glass/02`) lying,
    standing or leaning in it; the wall on the robot's side keeps 4.9 cm from the Panda's base, the one on
    the shelf's side ends at x = 0.13 m.
    """

    inner_x: float = 0.40
    inner_y: float = 0.40
    rim_z: float = 0.06  # under the lowest the forearm sweeps over the bin (0.099 m, link AABBs)
    # The wall on the shelf's side is a low lip: a carry out of the shelf comes in over it, low (declutter-4-dev
    # seed 2: a carried bottle's bottom 5.9 cm above the floor at x = 0.13 m touched a 6 cm wall there).
    near_rim_z: float = 0.02
    wall: float = 0.01  # walls and floor; the floor lies on the ground
    # Back from the shelf (carries sweep near the floor at x > 0.13) and out from the base: the base keeps 4.9 cm
    # from the wall on its side, over the free-motion planner's detour clearance (2.5 cm, `sim.free_motion`).
    offset: tuple[float, float] = (-0.08, -0.048)


class Bin:
    """The bin as boxes in the world frame, and its PyBullet body."""

    def __init__(self, config: BinConfig | None = None, hand: tuple[float, float, float] | None = None) -> None:
        self.config = c = config or BinConfig()
        hx, hy, _ = hand if hand is not None else hand_at_home()
        self.center_xy = (hx + c.offset[0], hy + c.offset[1])
        self.boxes = self._boxes()
        self.body_id: int | None = None

    def _boxes(self) -> list[ShelfBox]:
        c = self.config
        x, y = self.center_xy
        ox, oy, w = c.inner_x / 2 + c.wall, c.inner_y / 2 + c.wall, c.wall / 2
        zm, hz = (c.wall + c.rim_z) / 2, (c.rim_z - c.wall) / 2
        near_zm, near_hz = (c.wall + c.near_rim_z) / 2, (c.near_rim_z - c.wall) / 2
        return [
            ShelfBox("bin/floor", (x, y, w), (ox, oy, w)),
            ShelfBox("bin/near", (x + ox - w, y, near_zm), (w, oy, near_hz)),  # the lip on the shelf's side
            ShelfBox("bin/far", (x - ox + w, y, zm), (w, oy, hz)),
            ShelfBox("bin/inner", (x, y + oy - w, zm), (ox, w, hz)),  # the wall on the robot's side
            ShelfBox("bin/outer", (x, y - oy + w, zm), (ox, w, hz)),
        ]

    @property
    def opening(self) -> np.ndarray:
        """[[xmin, ymin, zmin], [xmax, ymax, zmax]] of the bin's inside (floor to rim)."""
        c = self.config
        x, y = self.center_xy
        return np.array(
            [
                [x - c.inner_x / 2, y - c.inner_y / 2, c.wall],
                [x + c.inner_x / 2, y + c.inner_y / 2, c.rim_z],
            ]
        )

    def contains(self, point: np.ndarray) -> bool:
        """True when a point lies inside the bin (below the rim)."""
        lo, hi = self.opening
        p = np.asarray(point)
        return bool(np.all(p >= lo) and np.all(p <= hi))

    def as_dict(self) -> dict:
        """The bin's inside as plain data for `info` (world frame)."""
        lo, hi = self.opening
        return {"center": ((lo + hi) / 2).tolist(), "half_extents": ((hi - lo) / 2).tolist()}

    def build(self, sim: BulletSim) -> int:
        """One static body of the five boxes, registered as "bin", `BodyKind.FIXTURE`: the robot and a carried
        object must not touch it (the contact monitor's rule for furniture)."""
        self.body_id = sim.register("bin", _compound(sim.client, self.boxes, BIN_COLOR), BodyKind.FIXTURE)
        return self.body_id


def _compound(client, boxes: list[ShelfBox], color: tuple[float, ...]) -> int:
    """A static multibody whose base is `boxes` (world frame), collision and visual shapes alike."""
    halves = [list(b.half_extents) for b in boxes]
    centers = [list(b.center) for b in boxes]
    n = len(boxes)
    col = client.createCollisionShapeArray([client.GEOM_BOX] * n, halfExtents=halves, collisionFramePositions=centers)
    vis = client.createVisualShapeArray(
        [client.GEOM_BOX] * n, halfExtents=halves, visualFramePositions=centers, rgbaColors=[list(color)] * n
    )
    body = client.createMultiBody(0.0, col, vis, basePosition=[0.0, 0.0, 0.0])
    client.changeDynamics(body, -1, lateralFriction=0.6)
    return body
