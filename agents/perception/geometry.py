"""Geometry checks at the perception boundary: what reaches the planners is finite, non-empty and solid.

A reconstruction can hand over an empty mesh, NaN vertices, zero-area faces (marching cubes makes
them; their normals are zero and send NaN rays into the grasp sampler's R-tree) or a flat sliver.
Such an instance is repaired where it can be and otherwise reported lost, with a box where it may be.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import trimesh

MIN_EXTENT_M = 0.005  # thinner than this in some axis: not a graspable solid
REGION_PAD_M = 0.01


def region_box(points: np.ndarray, pad: float = REGION_PAD_M) -> trimesh.Trimesh | None:
    """An axis-aligned box around finite points (padded), or None when there are none."""
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) == 0:
        return None
    lo, hi = pts.min(0) - pad, pts.max(0) + pad
    return trimesh.creation.box(bounds=np.stack([lo, hi]))


def _faces_usable(mesh: trimesh.Trimesh) -> np.ndarray:
    """Faces with area and a unit normal: trimesh zeroes the normal of a sliver too thin to orient, even where
    `nondegenerate_faces` still keeps it, and a zero normal is what poisons the grasp sampler."""
    return mesh.nondegenerate_faces() & (np.linalg.norm(mesh.face_normals, axis=1) > 0.5)


def clean_mesh(mesh: trimesh.Trimesh | None) -> tuple[trimesh.Trimesh | None, str]:
    """(repaired copy, "") or (None, why it cannot be used)."""
    if mesh is None or len(mesh.vertices) == 0 or len(mesh.faces) == 0:
        return None, "empty mesh"
    v = np.asarray(mesh.vertices, dtype=float)
    finite = np.all(np.isfinite(v), axis=1)
    if finite.all() and _faces_usable(mesh).all():
        ext = mesh.extents
        if np.any(ext < MIN_EXTENT_M):
            return None, f"flat: extents {np.round(ext, 4).tolist()} m"
        return mesh, ""  # already clean: the very same object, so planning on it is unchanged
    faces = np.asarray(mesh.faces)
    faces = faces[finite[faces].all(axis=1)]
    if len(faces) == 0:
        return None, "no face with finite vertices"
    out = trimesh.Trimesh(v, faces, process=True)  # merges duplicate vertices
    out.update_faces(_faces_usable(out))
    out.remove_unreferenced_vertices()
    if len(out.faces) == 0:
        return None, "only degenerate (zero-area) faces"
    ext = out.extents
    if np.any(ext < MIN_EXTENT_M):
        return None, f"flat: extents {np.round(ext, 4).tolist()} m"
    return out, ""


def checked_instance(inst):
    """(repaired InstanceEstimate, "", None) or (None, why, a box where it may be)."""
    mesh, why = clean_mesh(inst.mesh)
    if mesh is None:
        return None, why, region_box(getattr(inst.mesh, "vertices", np.empty((0, 3))))
    hull = inst.hull
    if hull is None or len(hull.faces) < 4 or not np.all(np.isfinite(hull.vertices)) or not hull.is_volume:
        try:
            hull = mesh.convex_hull
        except Exception as err:  # qhull on coplanar points
            return None, f"no convex hull ({type(err).__name__})", region_box(mesh.vertices)
    if mesh is inst.mesh and hull is inst.hull:
        return inst, "", None
    return replace(inst, mesh=mesh, hull=hull), "", None
