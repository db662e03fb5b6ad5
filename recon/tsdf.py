"""TSDF fusion of depth maps into a mesh (vectorised torch + scikit-image marching cubes), and the views to fuse."""

from __future__ import annotations

import math

import numpy as np
import torch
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

    Vectorised in float32 torch: camera coordinates are built from the grid's three axes by
    broadcasting (the voxel grid itself is never materialised), and the running mean is a sum and
    a count divided once at the end.
    """
    pad = 2 * truncation
    lo, hi = np.asarray(lower, dtype=float) - pad, np.asarray(upper, dtype=float) + pad
    dims = np.maximum(2, np.ceil((hi - lo) / voxel_size).astype(int) + 1)
    with torch.no_grad():
        volume = _fuse_volume(depths, Ks, viewmats, lo, dims, voxel_size, truncation)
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


def _camera_coordinate(V: np.ndarray, r: int, axes: list[torch.Tensor]) -> torch.Tensor:
    """Row r of V @ [x, y, z, 1] over the grid spanned by `axes` (float64 per axis, float32 on the grid)."""
    x = (V[r, 0] * axes[0]).float().view(-1, 1, 1)
    y = (V[r, 1] * axes[1]).float().view(1, -1, 1)
    z = (V[r, 2] * axes[2] + V[r, 3]).float().view(1, 1, -1)
    return x + y + z


def _fuse_volume(depths, Ks, viewmats, lo, dims, voxel_size, truncation) -> np.ndarray:
    """The fused TSDF volume [nx, ny, nz] (see `tsdf_fuse`)."""
    axes = [torch.from_numpy(lo[i] + voxel_size * np.arange(dims[i])) for i in range(3)]
    shape = tuple(int(d) for d in dims)
    tsdf = torch.zeros(shape)
    weight = torch.zeros(shape)
    seen = torch.zeros(shape, dtype=torch.bool)
    M, H, W = depths.shape
    depth_flat = torch.from_numpy(np.where(np.isfinite(depths), depths, 0.0)).float().reshape(M, -1)
    for m in range(M):
        V, K = viewmats[m], Ks[m]
        z = _camera_coordinate(V, 2, axes)
        front = z > 1e-6
        inv_z = 1.0 / torch.where(front, z, torch.ones_like(z))
        col = torch.floor(_camera_coordinate(V, 0, axes) * inv_z * float(K[0, 0]) + float(K[0, 2]))
        row = torch.floor(_camera_coordinate(V, 1, axes) * inv_z * float(K[1, 1]) + float(K[1, 2]))
        inside = front & (col >= 0) & (col < W) & (row >= 0) & (row < H)
        pix = torch.where(inside, row * W + col, torch.zeros_like(row)).long()
        d = torch.where(inside, depth_flat[m][pix], torch.zeros_like(z))
        empty = d <= 0
        sdf = torch.where(empty, torch.full_like(z, truncation), d - z)
        use = inside & (sdf >= -truncation)
        seen |= inside
        tsdf += torch.where(use, (sdf / truncation).clamp(-1.0, 1.0), torch.zeros_like(z))
        weight += use.float()
    volume = tsdf / weight.clamp(min=1)
    # Seen by some view but always more than the truncation behind a surface: inside the object.
    volume[(weight == 0) & seen] = -1.0
    volume[(weight == 0) & ~seen] = 1.0
    return volume.numpy()
