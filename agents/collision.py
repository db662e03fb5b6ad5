"""Collision world (python-fcl): the known shelf, obstacle convex hulls, and the swept gripper.

`C(P)` of Appendix D: the number of obstacles and shelf parts that a straight approach, the
grasp, and the lifted retreat with the object's hull attached would touch.
"""

from __future__ import annotations

import functools
from collections import OrderedDict
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

import fcl
import numpy as np
import trimesh

from agents import interrupt
from agents.gripper import MAX_OPENING, MESH_DIR, gripper_pieces
from dreamgrasp_env.sim.motion import LIFT, approach_distance
from dreamgrasp_env.sim.shelf import ShelfGeometry

SWEEP_STEP = 0.02  # m between checked via-poses
# panda_link5..7 (PyBullet link indices): the forearm and wrist, which follow the hand into the
# shelf and can sweep through objects in front of the one grasped.
ARM_LINKS = (4, 5, 6)
WIDTH_STEP = 0.005  # finger openings are rounded up to this for reuse of the hand's pieces


@dataclass(frozen=True, order=True)
class Body:
    """A collision world's key: a shelf box by name, or an instance (seen, or lost and kept as its region) by id.

    Typed, so that no module builds or parses "object 2" strings; `str()` is the name people read in reasons.
    """

    kind: Literal["lost", "object", "shelf"]
    id: int | str  # the instance id, or the shelf box's name

    @classmethod
    def object(cls, instance_id: int) -> Body:
        return cls("object", int(instance_id))

    @classmethod
    def lost(cls, instance_id: int) -> Body:
        return cls("lost", int(instance_id))

    @classmethod
    def shelf(cls, name: str) -> Body:
        return cls("shelf", str(name))

    def __str__(self) -> str:
        return {"object": f"object {self.id}", "lost": f"lost object {self.id}", "shelf": f"shelf/{self.id}"}[self.kind]


def _convex(vertices: np.ndarray, faces: np.ndarray | None = None) -> fcl.Convex:
    """An fcl convex from points (their hull is computed) or from a hull's vertices and faces."""
    if faces is None:
        hull = trimesh.convex.convex_hull(np.asarray(vertices, dtype=np.float64))
        vertices, faces = hull.vertices, hull.faces
    flat = np.hstack([np.full((len(faces), 1), 3), faces]).ravel().astype(np.int32)
    return fcl.Convex(np.asarray(vertices, dtype=np.float64), len(faces), flat)


class _Manager:
    """A dynamic AABB tree of named fcl objects."""

    def __init__(self) -> None:
        self.manager = fcl.DynamicAABBTreeCollisionManager()
        self.names: dict[int, Body | str] = {}
        self.objects: list[fcl.CollisionObject] = []
        self._geoms: list = []  # keep geometries alive: names are keyed by their id()

    def add(self, name: Body | str, geom, T: np.ndarray | None = None) -> fcl.CollisionObject:
        T = np.eye(4) if T is None else T
        obj = fcl.CollisionObject(geom, fcl.Transform(T[:3, :3], T[:3, 3]))
        self.names[id(geom)] = name
        self._geoms.append(geom)
        self.objects.append(obj)
        self.manager.registerObject(obj)
        return obj

    def setup(self) -> None:
        self.manager.setup()


@dataclass
class GripperBody:
    """Convex pieces of the hand in the grasp frame (opened to a width), optionally carrying a hull."""

    width: float
    attached: np.ndarray | None = None  # hull vertices in the grasp frame
    attached_faces: np.ndarray | None = None  # the hull's triangles, when `attached` is a hull already


def inflate(hull: trimesh.Trimesh, margin: float, max_stretch: float = 3.0) -> np.ndarray:
    """Vertices of a hull grown so that every face moves out by at least `margin`.

    Each vertex moves along its normal by margin / cos of the largest angle to an adjacent face's normal
    (at most `max_stretch` margins): pushing vertices by `margin` alone moves a box's faces out by only
    margin / sqrt(3), 7 mm of a 12 mm margin.
    """
    v = np.asarray(hull.vertices)
    if margin <= 0:
        return v
    normals = hull.vertex_normals
    faces = np.asarray(hull.faces)
    cos = np.ones(len(v))
    dots = np.einsum("fkd,fd->fk", normals[faces], hull.face_normals)  # [F,3] vertex normal . face normal
    np.minimum.at(cos, faces.ravel(), dots.ravel())
    return v + normals * (margin / np.clip(cos, 1.0 / max_stretch, 1.0))[:, None]


class CollisionWorld:
    """Static shelf boxes and obstacle hulls; checks gripper poses and whole grasp trajectories.

    Obstacles are grown by `margin` so that the robot's tracking error along the executed path
    (about a centimetre) does not turn a planned near miss into a contact.
    """

    def __init__(self, shelf: ShelfGeometry, obstacles: dict[Body, trimesh.Trimesh], margin: float = 0.012) -> None:
        self.shelf = shelf
        self.margin = margin
        self.world = _Manager()
        self.shelf_parts: set[Body] = set()  # the shelf's boxes (left to IK by `arm_hits`)
        for b in shelf.boxes:
            T = np.eye(4)
            T[:3, 3] = b.center
            self.world.add(Body.shelf(b.name), fcl.Box(*(2.0 * np.asarray(b.half_extents) + 2 * margin)), T)
            self.shelf_parts.add(Body.shelf(b.name))
        wrong = [k for k in obstacles if not isinstance(k, Body) or k.kind == "shelf"]
        if wrong:
            raise ValueError(f"obstacle keys must be Body.object or Body.lost, got {wrong}")
        for name, hull in obstacles.items():
            geom = _obstacle_convex(hull, margin)
            if id(geom) in self.world.names:  # two instances with the very same hull: each its own geometry
                geom = _convex(inflate(hull, margin))
            self.world.add(name, geom)
        self.world.setup()
        self._hand: dict[float, list[fcl.Convex]] = {}
        self._open: dict[float, tuple[_Manager, list[fcl.CollisionObject]]] = {}
        self._arm: _Manager | None = None
        self._arm_objects: list[fcl.CollisionObject] = []
        self.checks = 0

    def _body(self, body: GripperBody) -> tuple[_Manager, list[fcl.CollisionObject]]:
        """An AABB tree of the body's pieces; the hand's pieces are built once per (rounded-up) width."""
        width = float(np.ceil(body.width / WIDTH_STEP) * WIDTH_STEP)  # rounding up only widens the fingers
        if body.attached is None and width in self._open:
            return self._open[width]
        if width not in self._hand:
            self._hand[width] = _hand_convexes(width)
        m = _Manager()
        objs = [m.add("gripper", g) for g in self._hand[width]]
        if body.attached is not None:
            objs.append(m.add("carried", _convex(body.attached, body.attached_faces)))
        m.setup()
        if body.attached is None:
            self._open[width] = (m, objs)
        return m, objs

    def hits(self, body: GripperBody, poses: Iterable[np.ndarray], ignore: Iterable[Body] = ()) -> set[Body]:
        """World objects touched by the body at any of the poses (grasp frame -> world, 4x4)."""
        m, objs = self._body(body)
        ignore = set(ignore)
        hit: set[Body] = set()
        for T in poses:
            tf = fcl.Transform(np.asarray(T[:3, :3], dtype=np.float64), np.asarray(T[:3, 3], dtype=np.float64))
            for o in objs:
                o.setTransform(tf)
            m.manager.update()
            cdata = fcl.CollisionData(request=fcl.CollisionRequest(num_max_contacts=256, enable_contact=True))
            with interrupt.deferred():  # a stop raised inside fcl's callback would be swallowed
                self.world.manager.collide(m.manager, cdata, fcl.defaultCollisionCallback)
            self.checks += 1
            for c in cdata.result.contacts:
                for g in (c.o1, c.o2):
                    name = self.world.names.get(id(g))
                    if name is not None and name not in ignore:
                        hit.add(name)
        return hit

    def arm_hits(self, link_poses: list[list[np.ndarray]], ignore: Iterable[Body] = ()) -> set[Body]:
        """Obstacles the wrist links touch at any configuration (`link_poses`: per configuration, one
        world pose per `ARM_LINKS` link). Shelf parts are left to IK, which keeps the arm clear of them."""
        if self._arm is None:
            self._arm = _Manager()
            self._arm_objects = [self._arm.add("arm", _convex(v)) for v in arm_link_hulls()]
            self._arm.setup()
        ignore = set(ignore)
        hit: set[Body] = set()
        for poses in link_poses:
            for o, T in zip(self._arm_objects, poses, strict=True):
                o.setTransform(
                    fcl.Transform(np.asarray(T[:3, :3], dtype=np.float64), np.asarray(T[:3, 3], dtype=np.float64))
                )
            self._arm.manager.update()
            cdata = fcl.CollisionData(request=fcl.CollisionRequest(num_max_contacts=64, enable_contact=True))
            with interrupt.deferred():  # a stop raised inside fcl's callback would be swallowed
                self.world.manager.collide(self._arm.manager, cdata, fcl.defaultCollisionCallback)
            self.checks += 1
            for c in cdata.result.contacts:
                for g in (c.o1, c.o2):
                    name = self.world.names.get(id(g))
                    if name is not None and name not in self.shelf_parts and name not in ignore:
                        hit.add(name)
        return hit


_OBSTACLE_CACHE: OrderedDict[tuple[bytes, bytes, float], fcl.Convex] = OrderedDict()
OBSTACLE_CACHE_SIZE = 256  # hulls: a decision's MPC builds a world per predicted scene from a few dozen


def _obstacle_convex(hull: trimesh.Trimesh, margin: float) -> fcl.Convex:
    """The fcl convex of a hull grown by `margin`, shared by every world that holds the same hull: the MPC builds
    a world for each predicted scene, in which every instance but the moved one is unchanged, and computing the
    grown hull's convex hull again for each was a tenth of a retrieval decision. Keyed by the hull's numbers, so
    a cached geometry is the one `_convex(inflate(hull, margin))` would build."""
    v, f = np.ascontiguousarray(hull.vertices, dtype=np.float64), np.ascontiguousarray(hull.faces, dtype=np.int64)
    key = (v.tobytes(), f.tobytes(), float(margin))
    geom = _OBSTACLE_CACHE.get(key)
    if geom is None:
        geom = _OBSTACLE_CACHE[key] = _convex(inflate(hull, margin))
        if len(_OBSTACLE_CACHE) > OBSTACLE_CACHE_SIZE:
            _OBSTACLE_CACHE.popitem(last=False)
    else:
        _OBSTACLE_CACHE.move_to_end(key)
    return geom


@functools.lru_cache(maxsize=32)
def _hand_convexes(width: float) -> list[fcl.Convex]:
    """The hand's fcl convexes at one (rounded) opening, shared by every world: fcl objects only read
    their geometry, and rebuilding the hulls for each decision's world cost a tenth of the planning time."""
    return [_convex(p) for p in gripper_pieces(width)]


@functools.lru_cache(maxsize=1)
def arm_link_hulls() -> list[np.ndarray]:
    """Convex hull vertices of the `ARM_LINKS` collision meshes, in their link frames (PyBullet collides
    with these hulls: a non-static mesh body is its convex hull)."""
    return [
        np.asarray(trimesh.load(MESH_DIR / f"link{i + 1}.obj", force="mesh").convex_hull.vertices) for i in ARM_LINKS
    ]


def line_poses(
    T: np.ndarray, back: float, offset: np.ndarray | None = None, step: float = SWEEP_STEP
) -> list[np.ndarray]:
    """Via-poses from T moved `back` along -z to T, every `step` metres (plus a world offset)."""
    n = max(int(np.ceil(back / step)), 1)
    out = []
    for i in range(n + 1):
        P = T.copy()
        P[:3, 3] = T[:3, 3] - T[:3, 2] * back * (1.0 - i / n) + (0.0 if offset is None else offset)
        out.append(P)
    return out


@dataclass
class TrajectoryCheck:
    """Which world parts the approach and the retreat of one grasp touch; C(P) is their number."""

    approach: set[Body]
    retreat: set[Body]

    @property
    def hits(self) -> set[Body]:
        return self.approach | self.retreat

    @property
    def cost(self) -> int:
        return len(self.hits)


def check_grasp_trajectory(
    world: CollisionWorld,
    grasp: np.ndarray,
    width: float,
    carried_hull: trimesh.Trimesh | None,
    ignore: Iterable[Body] = (),
) -> TrajectoryCheck:
    """Approach with the gripper open, then the lifted retreat holding the object's hull (Appendix D)."""
    back = approach_distance(grasp[:3, 3], grasp[:3, 2], world.shelf.interior_bounds[0, 0])  # as the env plans
    approach = world.hits(GripperBody(MAX_OPENING), line_poses(grasp, back), ignore)
    attached = None
    if carried_hull is not None:
        inv = np.linalg.inv(grasp)
        attached = (np.c_[carried_hull.vertices, np.ones(len(carried_hull.vertices))] @ inv.T)[:, :3]
    lift = np.array([0.0, 0.0, LIFT])
    retreat_poses = line_poses(grasp, back, offset=lift)[::-1]
    # The object may rest on the board when the lift starts; the board counts only once it has lifted.
    faces = None if carried_hull is None else np.asarray(carried_hull.faces)
    held = GripperBody(width + 0.004, attached, faces)
    retreat = world.hits(held, retreat_poses, ignore)
    if carried_hull is not None and retreat & world.shelf_parts:
        retreat -= _left_behind(world, held, grasp, retreat_poses[-1], carried_hull, retreat, ignore)
    return TrajectoryCheck(approach, retreat)


def _left_behind(
    world: CollisionWorld,
    held: GripperBody,
    grasp: np.ndarray,
    end: np.ndarray,
    carried_hull: trimesh.Trimesh,
    hits: set[Body],
    ignore: Iterable[Body],
) -> set[Body]:
    """Shelf parts that the held object is within the margin of before it moves, and that the lift and retreat
    move it away from (an object standing by the back wall): a straight move that starts away from a convex
    box only gets farther from it. A reconstruction whose unseen back lies a few mm deeper than the truth put
    every grasp of such an object 'into' the back wall (declutter-4 seed 1047)."""
    start = world.hits(held, [grasp], ignore) & hits & world.shelf_parts
    move = end[:3, 3] - grasp[:3, 3]
    c = np.asarray(carried_hull.centroid)
    out = set()
    for b in world.shelf.boxes:
        name = Body.shelf(b.name)
        if name in start:
            lo, hi = np.asarray(b.center) - b.half_extents, np.asarray(b.center) + b.half_extents
            towards = np.clip(c, lo, hi) - c  # to the box's nearest point
            if float(np.dot(move, towards)) < 0.0:
                out.add(name)
    return out
