"""What the two views saw of a reconstructed instance, and hulls grown where they saw nothing.

Two front cameras see an object's front and sides; its back is the reconstruction's guess (the
prior's solid, the Gaussians' extrapolation). The planners should trust the seen surface more:
grasp contacts on it are preferred (`InstanceEstimate.seen_faces`), and the convex hull that the
collision checks use is pushed out by a margin at the vertices no view saw (`grow_unseen`), so an
obstacle's or a carried object's unknown back is given room.

A point counts as seen when some view's camera faces it (its normal points to the camera) and it
projects into that view's mask of its own instance: another object in front covers it in the mask,
so occlusion by neighbours needs no ray casting.

Where the prior found more than one shape consistent with the two silhouettes (a round bottle and a
pack turned corner-on look alike from two front cameras), the hull also takes in the shapes it did
not keep (`with_alternatives`): the planners avoid every solid the views allow, not the one recon chose.
"""

from __future__ import annotations

import numpy as np
import trimesh

UNSEEN_MARGIN = 0.006  # m: hull vertices no view saw move out by this (0 turns it off)


def seen_by_views(
    points: np.ndarray, normals: np.ndarray, instance_id: int, views: dict, grow_px: int = 1
) -> np.ndarray:
    """[N] bool: each world point (with its outward normal) faces some camera and lies in its mask there
    (the mask grown by `grow_px`: points on the outline project onto its edge pixels)."""
    from scipy.ndimage import binary_dilation

    points = np.asarray(points, dtype=float).reshape(-1, 3)
    normals = np.asarray(normals, dtype=float).reshape(-1, 3)
    seen = np.zeros(len(points), dtype=bool)
    masks = np.asarray(views["masks"])
    for v in range(len(masks)):
        c2w = np.asarray(views["cam2world"][v], dtype=float)
        K = np.asarray(views["K"][v], dtype=float)
        centre = c2w[:3, 3]
        facing = np.einsum("ij,ij->i", normals, centre - points) > 0
        pc = (points - centre) @ c2w[:3, :3]  # camera frame (OpenCV: z forward)
        z = pc[:, 2]
        ok = facing & (z > 1e-6)
        uv = (pc[:, :2] / np.where(z > 1e-6, z, 1.0)[:, None]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        u, w = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
        h, wd = masks[v].shape
        ok &= (u >= 0) & (u < wd) & (w >= 0) & (w < h)
        idx = np.nonzero(ok)[0]
        mine = masks[v] == instance_id
        if grow_px > 0:
            mine = binary_dilation(mine, iterations=grow_px)
        seen[idx] |= mine[w[idx], u[idx]]
    return seen


def seen_faces(mesh: trimesh.Trimesh, instance_id: int, views: dict) -> np.ndarray:
    """[F] bool: the mesh's faces whose centre some view saw."""
    if len(mesh.faces) == 0:
        return np.zeros(0, dtype=bool)
    return seen_by_views(mesh.triangles_center, mesh.face_normals, instance_id, views)


def seen_fraction(mesh: trimesh.Trimesh, faces_seen: np.ndarray) -> float:
    """Share of the mesh's area that the views saw."""
    area = np.asarray(mesh.area_faces)
    return float(area[faces_seen].sum() / area.sum()) if area.sum() > 0 else 0.0


def grow_unseen(hull: trimesh.Trimesh, instance_id: int, views: dict, margin: float = UNSEEN_MARGIN) -> trimesh.Trimesh:
    """The convex hull with every vertex that no view saw moved out by `margin`, along its normal's
    horizontal part: depth along the viewing rays is what two views leave open; the object's bottom
    stands on the board (unseen, yet known) and its top is seen from the cameras' height."""
    if margin <= 0 or len(hull.vertices) < 4:
        return hull
    out = np.asarray(hull.vertex_normals) * [1.0, 1.0, 0.0]  # judged and grown sideways (see above)
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-9)
    seen = seen_by_views(hull.vertices, out, instance_id, views, grow_px=2)  # hull vertices lie on the outline
    if seen.all():
        return hull
    v = np.asarray(hull.vertices) + out * (margin * ~seen)[:, None]
    try:
        return trimesh.convex.convex_hull(v)
    except Exception:  # qhull on a degenerate set: keep the hull as it was
        return hull


def with_alternatives(hull: trimesh.Trimesh, alternatives: np.ndarray | None) -> trimesh.Trimesh:
    """The convex hull of `hull` and the surface samples [Q, 3] of the shapes the views allow too."""
    if alternatives is None or len(alternatives) == 0:
        return hull
    try:
        return trimesh.convex.convex_hull(np.concatenate([np.asarray(hull.vertices), np.asarray(alternatives)]))
    except Exception:  # qhull on a degenerate set: keep the hull as it was
        return hull
