"""TSDF fusion of depth maps into a mesh (numpy + scikit-image marching cubes), and the views to fuse."""

from __future__ import annotations

import math

import numpy as np
import trimesh
from skimage.measure import marching_cubes

from recon.cameras import look_at_viewmat


def views_around_box(
    lower: np.ndarray, upper: np.ndarray, count: int, size: int, fov_deg: float = 40.0
) -> tuple[np.ndarray, np.ndarray]:
    """`count` cameras on a Fibonacci sphere around a box, far enough that the box fits: (Ks, viewmats)."""
    centre = 0.5 * (lower + upper)
    half_diag = 0.5 * float(np.linalg.norm(upper - lower))
    radius = 1.15 * max(half_diag, 1e-3) / math.sin(math.radians(fov_deg) / 2)
    f = 0.5 * size / math.tan(math.radians(fov_deg) / 2)
    K = np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])
    golden = math.pi * (3 - math.sqrt(5))
    mats = []
    for i in range(count):
        z = 1 - 2 * (i + 0.5) / count
        r = math.sqrt(1 - z * z)
        direction = np.array([r * math.cos(golden * i), r * math.sin(golden * i), z])
        mats.append(look_at_viewmat(centre + radius * direction, centre))
    return np.stack([K] * count), np.stack(mats)


def tsdf_fuse(
    depths: np.ndarray,  # [M, H, W] metric z-depth, 0 (or inf) where the ray sees nothing
    Ks: np.ndarray,  # [M, 3, 3]
    viewmats: np.ndarray,  # [M, 4, 4] world-to-camera
    lower: np.ndarray,
    upper: np.ndarray,
    voxel_size: float,
    truncation: float,
) -> trimesh.Trimesh:
    """Fuse depth maps into a truncated signed distance volume and extract its zero level set.

    A pixel with no surface marks its whole ray as free space (so silhouettes carve the volume).
    Voxels that views see only from deeper than the truncation behind a surface are inside; voxels
    no view sees are outside. Returns an empty mesh when nothing is occupied.
    """
    pad = 2 * truncation
    lo, hi = np.asarray(lower) - pad, np.asarray(upper) + pad
    dims = np.maximum(2, np.ceil((hi - lo) / voxel_size).astype(int) + 1)
    axes = [lo[i] + voxel_size * np.arange(dims[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    tsdf = np.zeros(len(grid))
    weight = np.zeros(len(grid))
    seen = np.zeros(len(grid), dtype=bool)
    H, W = depths.shape[1:]
    for depth, K, V in zip(depths, Ks, viewmats, strict=True):
        cam = grid @ V[:3, :3].T + V[:3, 3]
        z = cam[:, 2]
        front = z > 1e-6
        u = np.where(front, K[0, 0] * cam[:, 0] / np.where(front, z, 1) + K[0, 2], -1)
        v = np.where(front, K[1, 1] * cam[:, 1] / np.where(front, z, 1) + K[1, 2], -1)
        col, row = np.floor(u).astype(int), np.floor(v).astype(int)
        inside = front & (col >= 0) & (col < W) & (row >= 0) & (row < H)
        d = np.zeros(len(grid))
        d[inside] = depth[row[inside], col[inside]]
        empty = inside & ((d <= 0) | ~np.isfinite(d))
        sdf = np.where(empty, truncation, d - z)
        use = inside & (sdf >= -truncation)
        seen |= inside
        value = np.clip(sdf / truncation, -1.0, 1.0)
        tsdf[use] = (tsdf[use] * weight[use] + value[use]) / (weight[use] + 1)
        weight[use] += 1
    # Seen by some view but always more than the truncation behind a surface: inside the object.
    tsdf[(weight == 0) & seen] = -1.0
    tsdf[(weight == 0) & ~seen] = 1.0
    volume = tsdf.reshape(*dims)
    if volume.min() >= 0 or volume.max() <= 0:
        return trimesh.Trimesh()
    verts, faces, _, _ = marching_cubes(volume, level=0.0, spacing=(voxel_size,) * 3)
    mesh = trimesh.Trimesh(verts + lo, faces, process=True)
    # Where the level set runs through a grid corner, merged vertices collapse faces to zero area; their
    # zero normals would poison anything that casts rays or samples normals on the mesh downstream.
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if mesh.volume < 0:  # outward normals, whatever the level-set orientation convention
        mesh.invert()
    return mesh
