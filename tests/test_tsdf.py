"""TSDF fusion of exact depth maps of a known sphere gives a mesh within millimetres of it."""

from __future__ import annotations

import numpy as np
import pytest

from recon.synthetic import Primitive, render_primitives
from recon.tsdf import tsdf_fuse, views_around_box

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant


def test_tsdf_of_sphere_depths_is_within_millimetres():
    centre, radius = np.array([0.7, 0.05, 0.25]), 0.04
    lower, upper = centre - radius, centre + radius
    Ks, viewmats = views_around_box(lower, upper, count=24, size=96)
    sphere = [Primitive("sphere", tuple(centre), (radius,), (1, 1, 1))]
    depths = np.stack(
        [render_primitives(sphere, K, np.linalg.inv(V), 96, 96)[2] for K, V in zip(Ks, viewmats, strict=True)]
    )
    mesh = tsdf_fuse(depths, Ks, viewmats, lower, upper, voxel_size=0.002, truncation=0.008)
    assert mesh.is_watertight and mesh.nondegenerate_faces().all()
    # Chamfer, both ways: mesh vertices to the sphere, and sphere points to the mesh.
    to_sphere = np.abs(np.linalg.norm(mesh.vertices - centre, axis=1) - radius)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3))
    pts = centre + radius * pts / np.linalg.norm(pts, axis=1, keepdims=True)
    _, to_mesh, _ = mesh.nearest.on_surface(pts)
    chamfer = 0.5 * (to_sphere.mean() + to_mesh.mean())
    assert chamfer < 0.002, chamfer
    assert abs(mesh.volume - 4 / 3 * np.pi * radius**3) / (4 / 3 * np.pi * radius**3) < 0.08
