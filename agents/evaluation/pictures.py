"""Pictures of an episode step: the two input views the step was decided from, with the chosen grasp (and in
retrieval the target) drawn, and a third-person frame."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dreamgrasp_env.utils.transforms import quat_to_matrix

APPROACH_DRAWN_M = 0.08  # length of the drawn approach axis
TARGET_RING = (0, 255, 255)  # cyan ring at the target's pixel


def project(K: np.ndarray, world2cam: np.ndarray, point: np.ndarray) -> tuple[float, float] | None:
    """Pixel (u, v) of a world point in an OpenCV camera, or None behind it."""
    c = world2cam[:3, :3] @ point + world2cam[:3, 3]
    if c[2] <= 0:
        return None
    return (K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2])


def draw_grasp(rgb: np.ndarray, K: np.ndarray, cam2world: np.ndarray, grasp: np.ndarray):
    """The view with the grasp point (red circle) and its approach axis (yellow line) drawn, as a PIL image."""
    from PIL import Image, ImageDraw

    img = Image.fromarray(rgb)
    p = np.asarray(grasp[:3], dtype=float)
    z = quat_to_matrix(grasp[3:])[:, 2]
    world2cam = np.linalg.inv(cam2world)
    tail, tip = project(K, world2cam, p - APPROACH_DRAWN_M * z), project(K, world2cam, p)
    if tail is not None and tip is not None:
        d = ImageDraw.Draw(img)
        d.line([tail, tip], fill=(255, 255, 0), width=2)
        d.ellipse([tip[0] - 3, tip[1] - 3, tip[0] + 3, tip[1] + 3], outline=(255, 0, 0), width=2)
    return img


def draw_target(img, uv: tuple[float, float] | None):
    """A cyan ring at the target's pixel (nothing where the view does not show it)."""
    from PIL import ImageDraw

    if uv is not None:
        r = max(5.0, img.width / 24)
        ImageDraw.Draw(img).ellipse([uv[0] - r, uv[1] - r, uv[0] + r, uv[1] + r], outline=TARGET_RING, width=2)
    return img


def save_step(
    out: Path, k: int, obs: dict, frame: np.ndarray | None, grasp: np.ndarray | None, target: dict | None = None
) -> None:
    """`step<k>_views.png` (both views side by side: the observation step k is decided from, its grasp drawn, and
    `target`'s pixel ringed: an env's `info["target"]`) and, with a frame, `step<k>_third_person.png`."""
    from PIL import Image

    out.mkdir(parents=True, exist_ok=True)
    views = []
    for v in range(obs["rgb"].shape[0]):
        img = Image.fromarray(obs["rgb"][v])
        if grasp is not None:
            img = draw_grasp(obs["rgb"][v], obs["intrinsic_cv"][v], obs["cam2world"][v], grasp)
        views.append(np.asarray(draw_target(img, target_pixel(obs, v, target))))
    Image.fromarray(np.concatenate(views, axis=1)).save(out / f"step{k:02d}_views.png")
    if frame is not None:
        Image.fromarray(frame).save(out / f"step{k:02d}_third_person.png")


def target_pixel(obs: dict, view: int, target: dict | None) -> tuple[float, float] | None:
    """The target's pixel (u, v) in a view: `target["point"]` = (view, u, v) when the env gives one for this view,
    else the point of the target's mask farthest from its edge (None without masks or where it is hidden)."""
    if not target:
        return None
    point = target.get("point")
    if point is not None and int(point[0]) == view:
        return float(point[1]), float(point[2])
    if "masks" not in obs or "id" not in target:
        return None
    mask = np.asarray(obs["masks"][view]) == int(target["id"])
    if not mask.any():
        return None
    from scipy.ndimage import distance_transform_edt

    depth = distance_transform_edt(np.pad(mask, 1))[1:-1, 1:-1]
    v, u = np.unravel_index(int(np.argmax(depth)), depth.shape)
    return float(u), float(v)
