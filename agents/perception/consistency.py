"""Does an observation contradict a predicted scene? (single-recognition retrieval's check)

A predicted instance's convex hull projects to a convex polygon in each camera (the projection of a
convex body is the hull of its projected vertices). Pixels the observation's mask gives that
instance must fall inside it; occlusion only removes observed pixels, so it cannot raise a false
alarm. An instance whose observed pixels mostly fall outside its predicted silhouette, by clearly more
than the reconstruction left outside at recognition, moved where the prediction did not put it.
"""

from __future__ import annotations

import numpy as np
from matplotlib.path import Path as PixelPath

from agents.perception.scene import SceneEstimate

MIN_PIXELS = 20  # fewer observed pixels than this say nothing (mostly hidden)


def silhouette(vertices: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Boolean [H, W] image of the convex hull of `vertices` (world, [N,3]) seen by an OpenCV camera."""
    from scipy.spatial import ConvexHull, QhullError

    cam = (np.c_[vertices, np.ones(len(vertices))] @ world_to_cam.T)[:, :3]
    cam = cam[cam[:, 2] > 1e-3]  # in front of the camera
    out = np.zeros(shape, dtype=bool)
    if len(cam) < 3:
        return out
    uv = (cam @ K.T)[:, :2] / cam[:, 2:3]
    try:
        ring = uv[ConvexHull(uv).vertices]
    except QhullError:  # degenerate (a line): nothing to fill
        return out
    h, w = shape
    lo = np.clip(np.floor(ring.min(0)).astype(int), 0, [w - 1, h - 1])
    hi = np.clip(np.ceil(ring.max(0)).astype(int), 0, [w - 1, h - 1])
    xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    centres = np.c_[xs.ravel() + 0.5, ys.ravel() + 0.5]
    inside = PixelPath(ring).contains_points(centres).reshape(xs.shape)
    out[lo[1] : hi[1] + 1, lo[0] : hi[0] + 1] = inside
    return out


def inside_fractions(scene: SceneEstimate, obs: dict, grow_px: int = 1) -> dict[int, float]:
    """Per instance, the smallest fraction (over the views that show it) of its observed mask pixels inside its
    predicted silhouette. Needs `obs["masks"]`; {} without them."""
    masks = obs.get("masks")
    if masks is None:
        return {}
    from scipy.ndimage import binary_dilation

    masks = np.asarray(masks)
    K, E = np.asarray(obs["intrinsic_cv"], dtype=float), np.asarray(obs["extrinsic_cv"], dtype=float)
    out: dict[int, float] = {}
    for i, inst in scene.instances.items():
        for v in range(len(masks)):
            seen = masks[v] == i
            if seen.sum() < MIN_PIXELS:
                continue
            sil = silhouette(np.asarray(inst.hull.vertices), K[v], E[v], seen.shape)
            if grow_px:
                sil = binary_dilation(sil, iterations=grow_px)
            out[i] = min(out.get(i, 1.0), float(sil[seen].mean()))
    return out


def contradicted(
    scene: SceneEstimate,
    obs: dict,
    min_inside: float = 0.9,
    grow_px: int = 1,
    explained: dict[int, float] | None = None,
    drop: float = 0.15,
) -> dict[int, float]:
    """Instances whose observed mask pixels lie mostly outside their predicted silhouette in some view, with
    that view's inside fraction. Needs `obs["masks"]`; {} without them.

    `explained`: each instance's `inside_fractions` at recognition, where the prediction is the reconstruction
    itself. A reconstructed hull explains its own masks only so well (86 % inside for an object nobody touched,
    in the demo's retrieval), so an instance contradicts the prediction when its fraction falls below
    `min_inside` and more than `drop` below what recognition explained; without `explained`, below `min_inside`.
    """
    explained = explained or {}
    out: dict[int, float] = {}
    for i, inside in inside_fractions(scene, obs, grow_px).items():
        floor = min_inside if i not in explained else min(min_inside, explained[i] - drop)
        if inside < floor:
            out[i] = inside
    return out
