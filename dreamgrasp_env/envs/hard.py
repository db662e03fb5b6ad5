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

from dreamgrasp_env.objects.library import ObjectAsset, ObjectLibrary
from dreamgrasp_env.objects.textures import procedural_texture, texture_file
from dreamgrasp_env.sim.camera import CameraConfig

LYING_PROBABILITY = 0.5
HANDLE_TO_CAMERA_PROBABILITY = 0.5
HANDLE_YAW_JITTER = np.deg2rad(20.0)


@dataclass
class HardStyle:
    """What one hard scene drew, per object in scene order (recorded in `info["hard"]`)."""

    poses: list[str] = field(default_factory=list)  # "upright", "lying", "handle to camera k"
    textures: list[str] = field(default_factory=list)  # PNG paths

    def as_dict(self) -> dict:
        return {"poses": list(self.poses), "textures": len(self.textures)}


def lay_down(rng: np.random.Generator, library: ObjectLibrary, assets: list[ObjectAsset], style: HardStyle) -> list:
    """Each asset on one of its side rest poses with `LYING_PROBABILITY` (when it has one)."""
    out = []
    for asset in assets:
        poses = library.lying_poses(asset.spec.name)
        if poses and rng.uniform() < LYING_PROBABILITY:
            out.append(library.posed_asset(asset.spec.name, poses[int(rng.integers(len(poses)))]))
            style.poses.append("lying")
        else:
            out.append(asset)
            style.poses.append("upright")
    return out


def turn_handles(
    rng: np.random.Generator, assets: list[ObjectAsset], placements, cameras: list[CameraConfig], style: HardStyle
) -> None:
    """Turn upright mugs so the handle (the mesh's +x) points at a camera, with some jitter."""
    for k, (asset, pl) in enumerate(zip(assets, placements, strict=True)):
        if asset.spec.category != "mug" or style.poses[k] != "upright":
            continue
        if rng.uniform() < HANDLE_TO_CAMERA_PROBABILITY:
            c = int(rng.integers(len(cameras)))
            eye = np.asarray(cameras[c].eye, dtype=float)
            pl.yaw = float(np.arctan2(eye[1] - pl.xy[1], eye[0] - pl.xy[0]) + rng.uniform(-1, 1) * HANDLE_YAW_JITTER)
            style.poses[k] = f"handle to camera {c}"


def draw_textures(rng: np.random.Generator, n: int, style: HardStyle) -> list[Path]:
    """One procedural texture per object, as cached PNG paths."""
    paths = [texture_file(procedural_texture(rng)) for _ in range(n)]
    style.textures = [str(p) for p in paths]
    return paths
