"""The hard split's scenes (issue 16): what makes them hard is drawn here, from the env's generator.

- about half the objects rest on their side (a bottle lying, a pack on its face: `lying_poses`),
- an upright mug turns its handle toward one of the two cameras half the time,
- every object is printed with a procedural texture (stripes, a label, checks, noise),
- the light's direction, colour and strength vary by seed.

Only scenes of `object_split="hard"` draw these, so the easy split's scenes (and the published
protocols) are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dreamgrasp_env.objects.library import GRASP_SPAN, ObjectAsset, ObjectLibrary
from dreamgrasp_env.objects.textures import procedural_texture, texture_file
from dreamgrasp_env.sim.camera import CameraConfig

LYING_PROBABILITY = 0.5
HANDLE_TO_CAMERA_PROBABILITY = 0.5
HANDLE_YAW_JITTER = np.deg2rad(20.0)
# An object whose footprint is not round (a pack, a flat bottle, anything lying on its side) turns its narrow
# side across the shelf, within NARROW_YAW_SPAN of the shelf's width, as a lab stands what its hand can take.
# The hand closes across the narrow side only (the wide one is over the 7 cm a grasp spans), and its closing
# axis must be perpendicular to an approach that the Panda can execute in this compartment: measured, those
# enter from the front within 63 degrees of +x (`GraspConfig.min_forward`). Measured (2026-12-21): approaches
# from the side (approach . +x 0 to 0.4, 4 places, both sides) planned for 0 of 32 poses; top-down ones for 0 of
# 15 free grasps of a lying bottle (5 cm above a grasp 2-4 cm over the board, 7 of 8 arm configurations are in
# the top board's margin, and the primitive lifts 4 cm). Before this turn every pack had an executable grasp at
# 4 of 8 placements only (box/01-09 upright, at the yaws with the narrow side along the depth); box/03 upright
# and box/00 on its face 8 of 8 after it (benchmarks/hard_graspability.py).
NARROW_YAW_SPAN = np.deg2rad(30.0)


@dataclass
class HardStyle:
    """What one hard scene drew, per object in scene order (recorded in `info["hard"]`)."""

    poses: list[str] = field(default_factory=list)  # "upright", "lying", "handle to camera k"
    textures: list[str] = field(default_factory=list)  # PNG paths

    def as_dict(self) -> dict:
        return {"poses": list(self.poses), "textures": len(self.textures)}


@dataclass(frozen=True)
class PoseDraw:
    """One pose the split can draw for an instance: upright (random yaw), lying on rest pose `index`
    (`ObjectLibrary.lying_poses`), or an upright mug with its handle to camera `index`."""

    kind: str  # "upright", "lying", "handle"
    index: int = 0

    def __str__(self) -> str:
        return {"upright": "upright", "lying": f"lying {self.index}", "handle": f"handle to camera {self.index}"}[
            self.kind
        ]

    @classmethod
    def parse(cls, text: str) -> PoseDraw:
        """The draw `str(draw)` names ("upright", "lying K", "handle to camera K"); ValueError, one line, otherwise."""
        words = str(text).split()
        if words == ["upright"]:
            return cls("upright")
        if len(words) == 2 and words[0] == "lying" and words[1].isdigit():
            return cls("lying", int(words[1]))
        if len(words) == 4 and words[:3] == ["handle", "to", "camera"] and words[3].isdigit():
            return cls("handle", int(words[3]))
        raise ValueError(f"pose {text!r}: expected 'upright', 'lying K' or 'handle to camera K'")

    def check(self, library: ObjectLibrary, name: str, cameras: int = 2) -> None:
        """ValueError, one line, when the split never draws this pose for instance `name`."""
        lying = len(library.lying_poses(name))
        if self.kind == "lying" and self.index >= lying:
            raise ValueError(f"pose {str(self)!r}: {name} has {lying} lying pose(s) (0..{lying - 1})")
        if self.kind == "handle" and (library.spec(name).category != "mug" or self.index >= cameras):
            raise ValueError(f"pose {str(self)!r}: only a mug turns its handle, to camera 0..{cameras - 1}")


def pose_draws(library: ObjectLibrary, name: str, handles: int = 2) -> list[PoseDraw]:
    """Every pose a hard scene can draw for the instance: upright, each of its lying poses, and for a mug
    the handle turned to each of the `handles` cameras."""
    out = [PoseDraw("upright")]
    out += [PoseDraw("lying", k) for k in range(len(library.lying_poses(name)))]
    if library.spec(name).category == "mug":
        out += [PoseDraw("handle", c) for c in range(handles)]
    return out


def lay_down(
    rng: np.random.Generator,
    library: ObjectLibrary,
    assets: list[ObjectAsset],
    style: HardStyle,
    fixed: PoseDraw | None = None,
) -> list:
    """Each asset on one of its side rest poses with `LYING_PROBABILITY` (when it has one); with `fixed`
    (`reset(options={"pose": ...})`) every asset in that pose instead of a drawn one."""
    out = []
    for asset in assets:
        poses = library.lying_poses(asset.spec.name)
        if fixed is not None:
            lying = fixed.kind == "lying"
        else:
            lying = bool(poses) and rng.uniform() < LYING_PROBABILITY
        if lying:
            k = fixed.index if fixed is not None else int(rng.integers(len(poses)))
            out.append(library.posed_asset(asset.spec.name, poses[k]))
            style.poses.append("lying")
        else:
            out.append(asset)
            style.poses.append("upright")
    return out


def narrow_direction(asset: ObjectAsset) -> float | None:
    """Yaw (rad, asset frame) of the horizontal direction across which the footprint is narrowest; None when
    the hand spans it in every direction (at most `GRASP_SPAN` across)."""
    theta = np.deg2rad(np.arange(0.0, 180.0, 2.0))
    xy = np.asarray(asset.mesh.vertices)[:, :2]
    widths = np.ptp(xy @ np.stack([np.cos(theta), np.sin(theta)]), axis=0)
    if widths.max() <= GRASP_SPAN:
        return None
    return float(theta[int(np.argmin(widths))])


def turn_handles(
    rng: np.random.Generator,
    assets: list[ObjectAsset],
    placements,
    cameras: list[CameraConfig],
    style: HardStyle,
    fixed: PoseDraw | None = None,
) -> None:
    """Turn upright mugs so the handle (the mesh's +x) points at a camera, with some jitter, half the time (with
    `fixed`, as it says); and every other object whose footprint is not round so its narrow side spans the
    shelf's width (`NARROW_YAW_SPAN`)."""
    for k, (asset, pl) in enumerate(zip(assets, placements, strict=True)):
        if asset.spec.category != "mug" or style.poses[k] != "upright":
            narrow = narrow_direction(asset)
            if narrow is not None:
                flip = np.pi * int(rng.integers(2))
                pl.yaw = float(np.pi / 2 - narrow + flip + rng.uniform(-1, 1) * NARROW_YAW_SPAN)
            continue
        turn = fixed.kind == "handle" if fixed is not None else rng.uniform() < HANDLE_TO_CAMERA_PROBABILITY
        if turn:
            c = fixed.index if fixed is not None else int(rng.integers(len(cameras)))
            eye = np.asarray(cameras[c].eye, dtype=float)
            pl.yaw = float(np.arctan2(eye[1] - pl.xy[1], eye[0] - pl.xy[0]) + rng.uniform(-1, 1) * HANDLE_YAW_JITTER)
            style.poses[k] = f"handle to camera {c}"


def draw_textures(rng: np.random.Generator, n: int, style: HardStyle) -> list[Path]:
    """One procedural texture per object, as cached PNG paths."""
    paths = [texture_file(procedural_texture(rng)) for _ in range(n)]
    style.textures = [str(p) for p in paths]
    return paths
