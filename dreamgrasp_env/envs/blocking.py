"""A geometric test of whether a target can be approached through the shelf's open front.

The open Panda gripper moving straight in towards the target sweeps a volume: the two open
fingers (0.10 m across) near the grasp point, the hand (0.21 m across) behind them, back out of
the shelf. The target counts as ungraspable when every sweep in a fan of approach directions hits
an obstacle or the shelf, and as retrievable when some sweep is free once the obstacles are gone.
"""

from __future__ import annotations

import fcl
import numpy as np
import trimesh

from dreamgrasp_env.sim.shelf import Shelf

FINGER_SPAN = 0.10  # open fingers incl. their thickness, across the closing axis
FINGER_LENGTH = 0.055
HAND_SPAN = 0.21
HAND_THICKNESS = 0.07
FINGER_THICKNESS = 0.025
YAWS_DEG = np.arange(-40.0, 40.1, 10.0)
PITCHES_DEG = (0.0, 15.0)
HEIGHT_FRACTIONS = (0.35, 0.55, 0.75)


def _mesh_object(mesh: trimesh.Trimesh) -> fcl.CollisionObject:
    m = fcl.BVHModel()
    m.beginModel(len(mesh.vertices), len(mesh.faces))
    m.addSubModel(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32))
    m.endModel()
    return fcl.CollisionObject(m, fcl.Transform())


def _box_object(center: np.ndarray, R: np.ndarray, size: np.ndarray) -> fcl.CollisionObject:
    return fcl.CollisionObject(fcl.Box(*map(float, size)), fcl.Transform(R, center))


def _collides(a: fcl.CollisionObject, b: fcl.CollisionObject) -> bool:
    return fcl.collide(a, b, fcl.CollisionRequest(), fcl.CollisionResult()) > 0


def approach_sweeps(grasp_point: np.ndarray, front_x: float) -> list[list[fcl.CollisionObject]]:
    """Boxes swept by the open gripper for each approach of the fan, from outside the shelf to the grasp."""
    sweeps = []
    for yaw in np.deg2rad(YAWS_DEG):
        for pitch in np.deg2rad(PITCHES_DEG):
            d = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
            side = np.array([-np.sin(yaw), np.cos(yaw), 0.0])  # closing axis, horizontal
            up = np.cross(d, side)
            R = np.column_stack([d, side, up])
            # Fingers: from the grasp point back by their length.
            f_center = grasp_point - d * (FINGER_LENGTH / 2 - 0.01)
            fingers_left = _box_object(
                f_center + side * (FINGER_SPAN - FINGER_THICKNESS) / 2,
                R,
                np.array([FINGER_LENGTH, FINGER_THICKNESS, 0.02]),
            )
            fingers_right = _box_object(
                f_center - side * (FINGER_SPAN - FINGER_THICKNESS) / 2,
                R,
                np.array([FINGER_LENGTH, FINGER_THICKNESS, 0.02]),
            )
            # Hand and the sweep behind it, out to 8 cm before the open front.
            start = grasp_point - d * FINGER_LENGTH
            length = max((start[0] - (front_x - 0.08)) / max(d[0], 1e-3), 0.05)
            h_center = start - d * length / 2
            hand = _box_object(h_center, R, np.array([length, HAND_SPAN, HAND_THICKNESS]))
            # The finger volume swept from outside the shelf to the grasp (passing around the target).
            lane_len = length + FINGER_LENGTH
            lane_c = grasp_point - d * (lane_len / 2 + 0.0)
            lanes = [
                _box_object(
                    lane_c + s * side * (FINGER_SPAN - FINGER_THICKNESS) / 2,
                    R,
                    np.array([lane_len, FINGER_THICKNESS, 0.02]),
                )
                for s in (1.0, -1.0)
            ]
            sweeps.append([fingers_left, fingers_right, hand, *lanes])
    return sweeps


def blocked_fraction(target: trimesh.Trimesh, obstacles: list[trimesh.Trimesh], shelf: Shelf) -> tuple[float, float]:
    """(fraction of approaches blocked with the obstacles, fraction blocked by the shelf alone)."""
    shelf_objs = [_box_object(np.array(b.center), np.eye(3), 2 * np.array(b.half_extents)) for b in shelf.boxes]
    obst_objs = [_mesh_object(o.convex_hull) for o in obstacles]
    lo, hi = target.bounds
    centre = target.centroid
    front = shelf.interior_bounds[0, 0]
    total = blocked = shelf_blocked = 0
    for frac in HEIGHT_FRACTIONS:
        gp = np.array([centre[0], centre[1], lo[2] + frac * (hi[2] - lo[2])])
        for sweep in approach_sweeps(gp, front):
            total += 1
            hit_shelf = any(_collides(s, o) for s in sweep for o in shelf_objs)
            hit_obst = any(_collides(s, o) for s in sweep for o in obst_objs)
            shelf_blocked += hit_shelf
            blocked += hit_shelf or hit_obst
    return blocked / total, shelf_blocked / total


def is_retrieval_scene(target: trimesh.Trimesh, obstacles: list[trimesh.Trimesh], shelf: Shelf) -> bool:
    """Ungraspable now (every approach blocked), graspable once the obstacles are gone (some approach free)."""
    blocked, shelf_only = blocked_fraction(target, obstacles, shelf)
    return blocked == 1.0 and shelf_only < 1.0
