"""Antipodal grasp sampling on an instance mesh (Dex-Net style), for the Panda hand in a shelf.

FC-GQ-CNN (the paper's planner) needs TensorFlow 1 and downloaded weights; an antipodal sampler on
the reconstructed mesh gives the same kind of candidates: a surface point, a closing direction
inside its friction cone, the second contact where that line leaves the object (also inside its
cone), a width within the opening, and approach directions that enter the shelf through its open
front. Each grasp is scored; the best are kept.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

import numpy as np
import trimesh

from agents.gripper import MAX_OPENING, gripper_pieces
from dreamgrasp_env.utils.transforms import pose_to_vector

FRICTION = 0.5


@dataclass
class GraspConfig:
    """Sampler settings (seeded by the generator passed in)."""

    surface_points: int = 800
    friction: float = FRICTION
    width_margin: float = 0.01  # the opening must exceed the object's width by this
    finger_depths: tuple[float, ...] = (0.02, 0.005)  # contacts this far behind the grasp target (mid-pad first)
    approach_rolls: int = 18  # rotations about the closing axis tried per contact pair
    min_forward: float = 0.45  # approach . +x (into the shelf) at least this
    max_pitch_down_deg: float = 60.0
    max_pitch_up_deg: float = 10.0
    min_top_down_deg: float = 91.0  # approaches steeper than this come from above; off: the arm cannot enter
    keep: int = 300  # candidates kept per instance, after the finger-clearance check
    pool: int = 4000  # best-scored candidates the clearance check walks through to find `keep`
    # A low or small object (a toy or a mug on its side) leaves few grasps whose hand clears the board: when
    # fewer than `refill_below` of the kept ones clear the shelf, up to `refill_rounds` more draws are sampled
    # with `refill_rolls` approach rolls (finer pitch steps: the hand clears the board in a 15-30 degree band).
    refill_below: int = 60
    refill_rounds: int = 2
    refill_rolls: int = 36
    seen_weight: float = 0.15  # score added per contact on surface some view saw (reconstructions only)


@dataclass
class Grasp:
    """A grasp for one instance: pose of the grasp frame (z approach, y closing), width and score."""

    instance_id: int
    pose: np.ndarray  # [4,4] world
    width: float
    score: float
    meta: dict = field(default_factory=dict)

    def action(self) -> np.ndarray:
        """Position + quaternion xyzw, the env's grasp action vector."""
        return pose_to_vector(self.pose)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


@dataclass
class _Pairs:
    """Antipodal contact pairs [P]: first contacts, second contacts, closing axes (unit, p1 -> p2), quality."""

    p1: np.ndarray
    p2: np.ndarray
    axis: np.ndarray
    quality: np.ndarray

    @property
    def centre(self) -> np.ndarray:
        return (self.p1 + self.p2) / 2


def sample_antipodal(
    mesh: trimesh.Trimesh,
    instance_id: int,
    rng: np.random.Generator,
    config: GraspConfig | None = None,
    seen_faces: np.ndarray | None = None,
) -> list[Grasp]:
    """Scored antipodal grasps on `mesh` (world frame), best first. With `seen_faces` ([F] bool: the views
    saw that face) a contact on seen surface scores `seen_weight` more than one on the guessed back."""
    cfg = config or GraspConfig()
    if len(mesh.faces) == 0:
        return []
    cone = np.arctan(cfg.friction)
    points, faces, normals = _contact_candidates(mesh, rng, cfg)
    pairs = _antipodal_pairs(
        mesh, points, faces, normals, _closing_directions(normals, cone, rng), cone, cfg, seen_faces
    )
    if pairs is None:
        return []
    pair, roll_z = _approaches(pairs.axis, cfg)
    if not len(pair):
        return []
    grasps = _scored_grasps(mesh, instance_id, pairs, pair, roll_z, cfg)
    grasps.sort(key=lambda g: -g.score)
    return grasps[: cfg.keep]


def _contact_candidates(
    mesh: trimesh.Trimesh, rng: np.random.Generator, cfg: GraspConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First-contact candidates: (points [P, 3], their faces [P], the faces' normals [P, 3]), sampled over the
    surface plus the top band of the mesh, where rims and lips let cups and mugs be pinched."""
    points, faces = trimesh.sample.sample_surface(mesh, cfg.surface_points, seed=int(rng.integers(2**31)))
    top = mesh.bounds[1, 2]
    band = np.nonzero(mesh.triangles_center[:, 2] > top - 0.012)[0]
    if len(band):
        extra = rng.choice(band, size=min(len(band), cfg.surface_points // 4), replace=False)
        points = np.vstack([points, mesh.triangles_center[extra]])
        faces = np.r_[faces, extra]
    normals = mesh.face_normals[faces]
    usable = np.linalg.norm(normals, axis=1) > 0.5  # zero-area faces have zero normals: no closing direction
    if not usable.all():
        points, faces, normals = points[usable], faces[usable], normals[usable]
    return points, faces, normals


def _closing_directions(normals: np.ndarray, cone: float, rng: np.random.Generator) -> np.ndarray:
    """[P, 3] unit closing directions: into the object, tilted at random within the friction cone."""
    tilt = rng.uniform(0, cone * 0.7, len(normals))
    az = rng.uniform(0, 2 * np.pi, len(normals))
    a = _unit(np.cross(normals, rng.normal(size=normals.shape)))
    b = np.cross(normals, a)
    return _unit(
        -normals * np.cos(tilt)[:, None] + (a * np.cos(az)[:, None] + b * np.sin(az)[:, None]) * np.sin(tilt)[:, None]
    )


def _antipodal_pairs(
    mesh: trimesh.Trimesh,
    points: np.ndarray,
    faces: np.ndarray,
    normals: np.ndarray,
    d: np.ndarray,
    cone: float,
    cfg: GraspConfig,
    seen_faces: np.ndarray | None,
) -> _Pairs | None:
    """The contact pairs whose second contact (where the closing ray leaves the object within the opening) lies in
    its friction cone too, with their quality (and the seen-surface bonus); None when there are none."""
    origins = points + d * 1e-4
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, d, multiple_hits=True)
    if len(ray_idx) == 0:
        return None
    # The second contact is the farthest exit along the ray within the opening (passes through thin walls).
    dist = np.einsum("ij,ij->i", locs - points[ray_idx], d[ray_idx])
    max_w = MAX_OPENING - cfg.width_margin
    best: dict[int, int] = {}
    for k in range(len(ray_idx)):
        r = ray_idx[k]
        if dist[k] <= 2e-3 or dist[k] > max_w:
            continue
        if r not in best or dist[k] > dist[best[r]]:
            best[r] = k
    if not best:
        return None
    rs = np.fromiter(best.keys(), dtype=int)
    ks = np.fromiter(best.values(), dtype=int)
    p1, p2, axis = points[rs], locs[ks], d[rs]  # [P,3]
    n2 = mesh.face_normals[tri_idx[ks]]
    ok = np.einsum("ij,ij->i", n2, axis) >= np.cos(cone)  # second contact's normal must point along the closing
    p1, p2, axis, n2, n1 = p1[ok], p2[ok], axis[ok], n2[ok], normals[rs[ok]]
    if not len(p1):
        return None
    quality = 0.5 * (np.einsum("ij,ij->i", -n1, axis) + np.einsum("ij,ij->i", n2, axis))
    if seen_faces is not None and len(seen_faces) == len(mesh.faces):
        seen = np.asarray(seen_faces, dtype=float)
        quality = quality + cfg.seen_weight * (seen[faces[rs[ok]]] + seen[tri_idx[ks[ok]]])
    return _Pairs(p1, p2, axis, quality)


def _approaches(y: np.ndarray, cfg: GraspConfig) -> tuple[np.ndarray, np.ndarray]:
    """(pair index [G], approach direction [G, 3]): per closing axis, the `approach_rolls` directions perpendicular
    to it that enter the shelf from the front within the pitch limits, or come from above; in (pair, roll) order,
    as the scores tie-break."""
    ref = np.cross(y, [0.0, 0.0, 1.0])
    vertical = np.linalg.norm(ref, axis=1) < 1e-3
    ref[vertical] = np.cross(y[vertical], [1.0, 0.0, 0.0])
    ref = _unit(ref)
    ref2 = np.cross(y, ref)
    theta = np.linspace(0, 2 * np.pi, cfg.approach_rolls, endpoint=False)
    z = np.cos(theta)[None, :, None] * ref[:, None] + np.sin(theta)[None, :, None] * ref2[:, None]  # [P,R,3]
    pitch_down = np.degrees(np.arcsin(np.clip(-z[..., 2], -1, 1)))
    from_front = (
        (z[..., 0] >= cfg.min_forward) & (pitch_down >= -cfg.max_pitch_up_deg) & (pitch_down <= cfg.max_pitch_down_deg)
    )
    from_above = pitch_down >= cfg.min_top_down_deg  # where the compartment leaves room above
    pair, roll = np.nonzero(from_front | from_above)
    return pair, z[pair, roll]


def _scored_grasps(
    mesh: trimesh.Trimesh, instance_id: int, pairs: _Pairs, pair: np.ndarray, z: np.ndarray, cfg: GraspConfig
) -> list[Grasp]:
    """One grasp per (pair, approach) and finger depth, scored: contact quality, a frontal or top-down approach,
    near the object's vertical axis and centre of mass, a horizontal closing axis, not a thin stem."""
    centre, y = pairs.centre, pairs.axis[pair]
    x = np.cross(y, z)
    centre_axis = mesh.bounding_box.centroid
    com = mesh.center_mass if mesh.is_volume else mesh.convex_hull.center_mass
    off_axis = np.linalg.norm((centre[pair] - centre_axis)[:, :2], axis=1)
    lever = np.abs(centre[pair, 2] - com[2])  # grasps far from the centre of mass let the object swing
    # The hand is 0.21 m long along the closing axis: a vertical closing axis rarely fits a shelf.
    width = np.linalg.norm(pairs.p2 - pairs.p1, axis=1)[pair]
    thin = np.where(width < 0.015, 0.3, 0.0)  # a thin stem leaves no room for the arm's tracking error
    score = (
        pairs.quality[pair]
        + 0.3 * np.maximum(z[:, 0], -z[:, 2])
        - 2.0 * off_axis
        - 2.0 * lever
        - 0.8 * np.abs(y[:, 2])
        - thin
    )
    R = np.stack([x, y, z], axis=2)  # [G,3,3] columns x, y, z
    grasps: list[Grasp] = []
    for g in range(len(pair)):
        for depth in cfg.finger_depths:
            T = np.eye(4)
            T[:3, :3] = R[g]
            T[:3, 3] = centre[pair[g]] + z[g] * depth
            grasps.append(
                Grasp(
                    instance_id,
                    T,
                    float(width[g]),
                    float(score[g] + 2.0 * depth),
                    {"contacts": (pairs.p1[pair[g]], pairs.p2[pair[g]])},
                )
            )
    return grasps


class FingerClearance:
    """Checks that the open fingers reach a grasp without cutting through the object itself.

    Checked over the whole straight approach (its last `approach_length` metres) and at the grasp:
    this rejects pinches of a cup's front wall (the inner finger would pass through the wall). A
    convex piece moved along a line sweeps the convex hull of its start and end, so each hand
    piece is one swept convex in the grasp frame, built once: one test per piece and grasp (13
    via-poses per piece before, 2.2 s of a 6.5 s declutter plan).
    """

    def __init__(self, mesh: trimesh.Trimesh, approach_length: float = 0.12, margin: float = 0.004) -> None:
        import fcl

        # Grown a little: the simulator's convex pieces fill shallow concavities the mesh has.
        vertices = np.asarray(mesh.vertices) + np.asarray(mesh.vertex_normals) * margin
        bvh = fcl.BVHModel()
        bvh.beginModel(len(vertices), len(mesh.faces))
        bvh.addSubModel(np.asarray(vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32))
        bvh.endModel()
        self._fcl = fcl
        self.object = fcl.CollisionObject(bvh, fcl.Transform())
        # The whole open hand: neither a finger nor the palm may pass through the object on the way in.
        self.pads = [fcl.CollisionObject(g, fcl.Transform()) for g in _swept_hand(MAX_OPENING, approach_length)]
        self.approach_length = approach_length

    def __call__(self, grasp: Grasp) -> bool:
        fcl = self._fcl
        T = grasp.pose
        tf = fcl.Transform(np.asarray(T[:3, :3], dtype=np.float64), np.asarray(T[:3, 3], dtype=np.float64))
        for o in self.pads:
            o.setTransform(tf)
            if fcl.collide(o, self.object, fcl.CollisionRequest(), fcl.CollisionResult()):
                return False
        return True


@functools.lru_cache(maxsize=4)
def _swept_hand(width: float, length: float) -> list:
    """fcl convexes of the hand's pieces (grasp frame) swept `length` back along -z: hull of both ends."""
    from agents.collision import _convex

    back = np.array([0.0, 0.0, -length])
    return [_convex(np.vstack([p, p + back])) for p in gripper_pieces(width)]
