"""The object library: procedural tableware and pybullet_data household meshes, with a train/test split.

An instance is identified by a name such as ``"bottle/03"`` or ``"duck"``. Its mesh is upright
(z up) with the origin at its centre of mass, so a PyBullet body pose is the mesh pose.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet_data
import trimesh

from dreamgrasp_env.objects.collision import CoacdParams, convex_pieces
from dreamgrasp_env.objects.procedural import PROCEDURAL, PROCEDURAL_HARD

LIBRARY_SEED = 20250701  # fixes the procedural instances, like a dataset's files
INSTANCES_PER_CLASS = 10

# name -> (label, path in pybullet_data, target largest extent in metres, up axis of the file, split);
# up axis "stable" rests the mesh in its most likely stable pose (for shapes with no natural up).
HOUSEHOLD: dict[str, tuple[str, str, float, str, str]] = {
    "household_mug": ("mug", "urdf/mug.obj", 0.11, "z", "train"),
    "duck": ("duck", "duck.obj", 0.11, "y", "train"),
    "teddy": ("teddy bear", "teddy2_VHACD_CHs.obj", 0.14, "y", "test"),
    "toy_cylinder": ("cylinder", "toys/cylinder.obj", 0.09, "y", "train"),  # standing, as on a shape sorter
    "toy_prism": ("prism", "toys/prism.obj", 0.09, "z", "test"),
    "toy_cube": ("cube", "toys/cube.obj", 0.06, "z", "train"),
}
RANDOM_URDFS = [f"{i:03d}" for i in range(10)]  # a fixed subset of pybullet_data/random_urdfs
RANDOM_URDF_TEST = {"008", "009"}
MIN_BLOB_HEIGHT = 0.06

# The hard split (issue 16): shapes that are not solids of revolution (packs, flat bottles: all of their
# instances), and beside them the test instances that are not (mugs, whose handles a hard scene may turn
# toward a camera; a blob) and a few that are, to be laid on their side. Hard scenes texture every object,
# lay about half of them down and vary the lighting by seed (`dreamgrasp_env.envs.hard`).
HARD_EXTRA = ("mug/04", "mug/09", "duck", "random/008", "bottle/04", "beer_bottle/09", "cup/04", "wine_glass/09")
# The object splits an env draws from: "easy" is "test" (today's scenes); "all" is train and test.
OBJECT_SPLITS = ("train", "test", "easy", "hard", "all")
LYING_MIN_HEIGHT = 0.03  # a rest pose lower than this is not offered (too flat to see or grasp)
LYING_MAX_RADIUS = 0.09  # nor one whose footprint would not leave room for others
# The widest a Panda grasp spans: the hand opens 8 cm and a grasp keeps 1 cm spare for the approach
# (`agents.grasps.GraspConfig.width_margin`).
GRASP_SPAN = 0.07
SOLID_SLABS = ("box", "flat_bottle")  # categories with no rim, handle or neck a finger could take on the face

# Instances that fail the library's acceptance check (`agents.evaluation.library_check`: alone in
# the shelf, the oracle grasps and carries them out at >= 95 % of seeded placements), with the
# measured reason. They stay addressable by name but are never drawn into a scene.
# Measured with `python benchmarks/library_graspability.py --seeds 8 --execute` (2026-12-16).
EXCLUDED: dict[str, str] = {
    "teddy": "no placement: 0.14 m tall and wide, it tips or leaves the board in 50 of 50 draws",
    "toy_prism": "no placement: never settles upright on the board (0 of 8 seeds, 50 draws each)",
    "toy_cylinder": "no placement: rolls or tips on the board (0 of 8 seeds); before, 2 of 4 grasps closed on air",
    "random/000": "no placement: never settles upright on the board (0 of 8 seeds, 50 draws each)",
    # The next four are 6-7 cm tall and fail at the same placement (seed 1): no straight front
    # approach reaches that low spot. Tilted approaches from above would bring them back.
    "random/003": "7 of 8 placements: no executable grasp at seed 1",
    "random/004": "7 of 8 placements: no executable grasp at seed 1",
    "random/009": "7 of 8 placements: no executable grasp at seed 1",
    "toy_cube": "7 of 8 placements: no executable grasp at seed 1",
    "random/005": "5 of 6 placements (benchmark seeds 0-3, test seeds 101-102): no executable grasp at seed 101",
}


@dataclass(frozen=True)
class ObjectSpec:
    """What names an instance: label for prompts, category, split, and where its mesh comes from."""

    name: str
    label: str
    category: str
    split: str
    source: str  # "procedural" or a path inside pybullet_data
    up_axis: str = "z"  # "x", "y", "z" or "stable"
    index: int = 0
    target_extent: float = 0.0
    hard: bool = False  # in the hard split's pool


@dataclass
class ObjectAsset:
    """An instance ready to spawn: visual mesh (object frame) and convex collision pieces."""

    spec: ObjectSpec
    mesh: trimesh.Trimesh
    collision_pieces: list[np.ndarray] = field(repr=False)
    cache_hit: bool = True
    mass: float = 0.2
    rest: np.ndarray = field(default_factory=lambda: np.eye(3), repr=False)  # [3,3] library frame -> this asset's frame

    @property
    def bottom_offset(self) -> float:
        """Height of the origin (centre of mass) above the object's lowest point when upright."""
        return float(-self.mesh.bounds[0, 2])

    @property
    def footprint_radius(self) -> float:
        """Radius of the smallest origin-centred circle containing the mesh's xy projection."""
        return float(np.max(np.linalg.norm(self.mesh.vertices[:, :2], axis=1)))


_UP_TO_Z = {
    "x": trimesh.transformations.rotation_matrix(-np.pi / 2, [0, 1, 0]),
    "y": trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]),
    "z": np.eye(4),
}


def _upright_and_centred(mesh: trimesh.Trimesh, up_axis: str) -> trimesh.Trimesh:
    """Turn the mesh's up axis to z (or rest it in its most likely stable pose), origin at the centre of mass."""
    mesh = mesh.copy()
    if up_axis == "stable":
        transforms, probs = mesh.convex_hull.compute_stable_poses(n_samples=1, threshold=0.0)
        if len(transforms):
            mesh.apply_transform(transforms[int(np.argmax(probs))])
    else:
        mesh.apply_transform(_UP_TO_Z[up_axis])
    centre = mesh.center_mass if mesh.is_volume else mesh.convex_hull.center_mass
    mesh.apply_translation(-centre)
    return mesh


class ObjectLibrary:
    """All instances, their split, and cached assets (decompositions persist on disk)."""

    def __init__(self, coacd_params: CoacdParams | None = None) -> None:
        self.coacd_params = coacd_params or CoacdParams()
        self.specs: dict[str, ObjectSpec] = {}
        for category, (label, _) in PROCEDURAL.items():
            for i in range(INSTANCES_PER_CLASS):
                split = "test" if i % 5 == 4 else "train"
                self.specs[f"{category}/{i:02d}"] = ObjectSpec(
                    f"{category}/{i:02d}", label, category, split, "procedural", index=i
                )
        for name, (label, path, extent, up, split) in HOUSEHOLD.items():
            self.specs[name] = ObjectSpec(name, label, name, split, path, up_axis=up, target_extent=extent)
        for idx in RANDOM_URDFS:
            split = "test" if idx in RANDOM_URDF_TEST else "train"
            self.specs[f"random/{idx}"] = ObjectSpec(
                f"random/{idx}", "toy", "random", split, f"random_urdfs/{idx}/{idx}.obj", "stable", target_extent=0.068
            )
        for category, (label, _) in PROCEDURAL_HARD.items():
            for i in range(INSTANCES_PER_CLASS):
                name = f"{category}/{i:02d}"
                self.specs[name] = ObjectSpec(name, label, category, "hard", "procedural", index=i, hard=True)
        for name in HARD_EXTRA:
            self.specs[name] = dataclasses.replace(self.specs[name], hard=True)

    def names(self, split: str = "all", include_excluded: bool = False) -> list[str]:
        """Instance names of a split (`OBJECT_SPLITS`), in a fixed order; without `EXCLUDED` ones.

        "easy" is "test"; "all" is train and test (the hard split's own shapes are in "hard" only).
        """
        if split not in OBJECT_SPLITS:
            raise ValueError(f"split must be one of {', '.join(OBJECT_SPLITS)}, got {split!r}")
        split = "test" if split == "easy" else split

        def member(s: ObjectSpec) -> bool:
            if split == "hard":
                return s.hard
            return s.split in ("train", "test") if split == "all" else s.split == split

        return [n for n, s in self.specs.items() if member(s) and (include_excluded or n not in EXCLUDED)]

    def spec(self, name: str) -> ObjectSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise KeyError(f"unknown object {name!r}; known: {', '.join(self.specs)}") from None

    def mesh(self, name: str) -> trimesh.Trimesh:
        """Upright visual mesh of an instance, origin at its centre of mass (a copy)."""
        return self._mesh(name).copy()

    @functools.cache  # noqa: B019 - the library lives as long as the process
    def _mesh(self, name: str) -> trimesh.Trimesh:
        spec = self.spec(name)
        if spec.source == "procedural":
            table = PROCEDURAL_HARD if spec.category in PROCEDURAL_HARD else PROCEDURAL
            _, make = table[spec.category]
            offset = len(PROCEDURAL) if table is PROCEDURAL_HARD else 0
            seed = np.random.SeedSequence([LIBRARY_SEED, offset + list(table).index(spec.category), spec.index])
            mesh = make(np.random.default_rng(seed))
        else:
            mesh = trimesh.load(Path(pybullet_data.getDataPath()) / spec.source, force="mesh", process=True)
            mesh.merge_vertices()
            mesh.apply_scale(spec.target_extent / float(np.max(mesh.extents)))
        mesh = _upright_and_centred(mesh, spec.up_axis)
        if spec.category == "random" and mesh.extents[2] < MIN_BLOB_HEIGHT:
            # The random blobs are flat; stretch them to a height a gripper can get its fingers around.
            mesh.apply_scale([1.0, 1.0, MIN_BLOB_HEIGHT / mesh.extents[2]])
        mesh.apply_translation(-(mesh.center_mass if mesh.is_volume else mesh.convex_hull.center_mass))
        return mesh

    def footprint_radius(self, name: str) -> float:
        """Radius of the instance's xy footprint about its origin (no collision shapes needed)."""
        return float(np.max(np.linalg.norm(self._mesh(name).vertices[:, :2], axis=1)))

    def asset(self, name: str) -> ObjectAsset:
        """Mesh plus convex collision pieces (coacd, cached on disk by mesh hash)."""
        return self._asset(name)

    @functools.cache  # noqa: B019
    def _asset(self, name: str) -> ObjectAsset:
        mesh = self._mesh(name)
        pieces, hit = convex_pieces(mesh, self.coacd_params)
        return ObjectAsset(self.spec(name), mesh, pieces, cache_hit=hit)

    def lying_poses(self, name: str) -> list[np.ndarray]:
        """Rotations [3,3] that rest the instance on its side, most likely first (trimesh's stable poses of
        its convex hull, the upright one and those lower than `LYING_MIN_HEIGHT` or wider than
        `LYING_MAX_RADIUS` left out, and a pack's or a flat bottle's on its face when both sides of its footprint
        are over `GRASP_SPAN`);
        empty for an instance with none."""
        return [r.copy() for r in self._lying_poses(name)]

    @functools.cache  # noqa: B019
    def _lying_poses(self, name: str) -> tuple[np.ndarray, ...]:
        mesh = self._mesh(name)
        transforms, probs = mesh.convex_hull.compute_stable_poses(n_samples=1, threshold=0.02)
        out = []
        for T in transforms[np.argsort(-probs)]:
            R = T[:3, :3]
            if R[2, 2] > np.cos(np.deg2rad(20.0)):  # the upright pose (or near it)
                continue
            v = mesh.vertices @ R.T
            if np.ptp(v[:, 2]) < LYING_MIN_HEIGHT or np.max(np.linalg.norm(v[:, :2], axis=1)) > LYING_MAX_RADIUS:
                continue
            if self.spec(name).category in SOLID_SLABS and min(np.ptp(v[:, :2], axis=0)) > GRASP_SPAN:
                # A pack or a flat bottle on its face, 4.8-6.5 cm high and 7.5-10.6 cm across its narrower side
                # (box/03, 05, 06, 07, 09; flat_bottle/01, 06, 07): the hand spans only its height, and a vertical
                # closing axis puts a finger under the board. Measured (benchmarks/hard_graspability.py, 8
                # placements): the packs 0 of 8, the flat bottles 1, 1 and 2 of 8.
                continue
            out.append(R)
        return tuple(out)

    def posed_asset(self, name: str, rest: np.ndarray) -> ObjectAsset:
        """The instance turned by `rest` [3,3] about its centre of mass (mesh and collision pieces), as one
        asset: a body spawned upright from it rests as the turned object (a bottle on its side)."""
        base = self._asset(name)
        R = np.asarray(rest, dtype=float)
        mesh = base.mesh.copy()
        mesh.apply_transform(np.block([[R, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))
        pieces = [np.asarray(p) @ R.T for p in base.collision_pieces]
        return ObjectAsset(base.spec, mesh, pieces, cache_hit=base.cache_hit, mass=base.mass, rest=R)


@functools.lru_cache(maxsize=1)
def default_library() -> ObjectLibrary:
    """The process-wide library (its meshes and decompositions are cached)."""
    return ObjectLibrary()
