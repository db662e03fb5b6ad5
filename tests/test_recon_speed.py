"""The fast reconstruction's parts: vectorised TSDF, the small Adam, the plateau stop, the cropped EDT, the belief
initialisation, the camera bank and coarse-to-fine, each against what it replaces or what it promises."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy import ndimage

from recon import load_preset, reconstruct
from recon.gaussians import init_model
from recon.metrics import iou as mask_iou
from recon.pipeline import believed_solids
from recon.priors.beliefs import edge_distance
from recon.priors.shelf import ShelfPrior
from recon.render import render_instance_masks
from recon.stages.segment import segment
from recon.synthetic import SHELF_WORKSPACE, Primitive, demo_primitives, front_views, render_primitives
from recon.training import Adam, Plateau
from recon.tsdf import tsdf_fuse, views_around_box
from recon.views import Workspace, make_views

LABELS = {1: "ball", 2: "box", 3: "can"}


# numerics: outcome-sensitive, run again under a second CPU variant (.ci/run); one_thread: conftest.py
pytestmark = [pytest.mark.numerics, pytest.mark.usefixtures("one_thread")]


@pytest.fixture(scope="module")
def scene():
    return front_views(demo_primitives(), size=96)


@pytest.fixture(scope="module")
def views(scene):
    v, _ = make_views({k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}, LABELS)
    return v


def _tsdf_reference(depths, Ks, viewmats, lower, upper, voxel_size, truncation) -> np.ndarray:
    """The numpy float64 loop the vectorised fusion replaced (running mean per view), as a volume."""
    pad = 2 * truncation
    lo, hi = np.asarray(lower) - pad, np.asarray(upper) + pad
    dims = np.maximum(2, np.ceil((hi - lo) / voxel_size).astype(int) + 1)
    axes = [lo[i] + voxel_size * np.arange(dims[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    tsdf, weight, seen = np.zeros(len(grid)), np.zeros(len(grid)), np.zeros(len(grid), dtype=bool)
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
    tsdf[(weight == 0) & seen] = -1.0
    tsdf[(weight == 0) & ~seen] = 1.0
    return tsdf.reshape(*dims)


def test_vectorised_tsdf_matches_the_numpy_loop_it_replaced():
    from recon.tsdf import _fuse_volume

    centre = np.array([0.7, 0.05, 0.25])
    lower, upper = centre - 0.06, centre + 0.06
    Ks, viewmats = views_around_box(lower, upper, count=12, size=48)
    prims = [
        Primitive("sphere", tuple(centre), (0.03,), (1, 1, 1)),
        Primitive("box", tuple(centre + [0.03, 0.02, -0.02]), (0.02, 0.015, 0.03), (1, 1, 1)),
    ]
    depths = np.stack(
        [render_primitives(prims, K, np.linalg.inv(V), 48, 48)[2] for K, V in zip(Ks, viewmats, strict=True)]
    )
    depths[0, :5] = np.inf  # rays that see nothing, either way of saying it
    voxel, trunc = 0.004, 0.012
    ref = _tsdf_reference(depths, Ks, viewmats, lower, upper, voxel, trunc)
    lo = np.asarray(lower) - 2 * trunc
    dims = np.array(ref.shape)
    got = _fuse_volume(depths, Ks, viewmats, lo, dims, voxel, trunc)
    assert got.shape == ref.shape
    # float32 against float64: a voxel whose projection sits on a pixel edge may fall on the other side.
    assert np.mean(np.abs(got - ref) < 1e-4) > 0.999
    mesh = tsdf_fuse(depths, Ks, viewmats, lower, upper, voxel, trunc)
    assert mesh.is_watertight and len(mesh.faces) > 100


def test_adam_follows_torch_adam_and_keeps_its_state_layout():
    torch.manual_seed(0)
    a = torch.randn(40, 3, requires_grad=True)
    b = a.detach().clone().requires_grad_(True)
    ours = Adam([{"params": [a], "lr": 1e-2, "name": "means"}], eps=1e-15)
    theirs = torch.optim.Adam([{"params": [b], "lr": 1e-2}], eps=1e-15)
    for _ in range(30):
        for x, opt in ((a, ours), (b, theirs)):
            (x**3).sin().sum().backward()
            opt.step()
            opt.zero_grad()
    # Same update rule, another order of float32 operations (and another CPU's vector kernels): each of the 30
    # steps may round the parameter apart by about an ulp of |a| <= 3, and the sin(x^3) gradient feeds it
    # back; 30 steps x 4 ulps bounds it. A wrong rule (bias correction, eps placement) is off by ~lr = 1e-2.
    torch.testing.assert_close(a, b, rtol=0, atol=30 * 4 * torch.finfo(torch.float32).eps * 3)
    assert set(ours.state[a]) >= {"exp_avg", "exp_avg_sq"} and ours.param_groups[0]["name"] == "means"


def test_plateau_stops_on_a_flat_loss_and_not_on_a_falling_one():
    plateau = Plateau(window=5, tolerance=0.01, min_iterations=12)
    falling = [100.0 * 0.9**i for i in range(40)]
    assert not any(plateau.reached(falling[: i + 1], i) for i in range(40))
    flat = [10.0 - 0.001 * i for i in range(40)]
    stops = [i for i in range(40) if plateau.reached(flat[: i + 1], i)]
    assert stops and stops[0] == 11  # the first step allowed (12 iterations done)
    assert not Plateau(window=0).reached(flat, 39)


def test_edge_distance_on_the_region_box_equals_the_whole_plane_transform():
    rng = np.random.default_rng(0)
    for k in range(100):
        region = np.zeros((50, 30), dtype=bool)
        r0, r1 = sorted(rng.integers(0, 50, 2))
        c0, c1 = sorted(rng.integers(0, 30, 2))
        region[r0 : r1 + 1, c0 : c1 + 1] = True
        region &= rng.random(region.shape) > 0.1
        if k == 0:
            region[:] = True  # touching every border: the border counts as outside
        if k == 1:
            region[:] = False
        expected = ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1]
        np.testing.assert_array_equal(edge_distance(region), expected)


def test_belief_init_starts_on_the_solids_with_one_feature_direction_per_instance(views):
    config = load_preset("dreamgrasp_builtin_300", {"model": {"num_gaussians": 3000, "init": "belief"}})
    ws = Workspace.from_any(SHELF_WORKSPACE)
    generator = torch.Generator().manual_seed(0)
    prior = ShelfPrior(config.prior, views, ws, "auto", generator)
    solids = believed_solids(prior, views, ws, config)
    assert sorted(solids) == [1, 2, 3] and prior.updated_at == 0  # the prior's own beliefs, fitted once
    model = init_model(views, ws, config.model, generator, solids)
    assert len(model) <= 3000
    pts = model.means.detach().numpy().astype(float)
    distance = np.min([s.distance_outside(pts) for s in solids.values()], axis=0)
    # On a solid's surface, within the band of one, or in an object's own hull within twice the band of its solid.
    assert np.all(distance <= 2 * config.model.belief_band + 1e-6)
    assert np.mean(distance < 1e-6) > 1 - config.model.belief_hull_fraction - 0.01
    # Right after the init the segmentation already finds the instances at the input views.
    seg = segment(model, views, LABELS, config.segmentation, "auto")
    assert seg.instance_ids == [1, 2, 3]
    counts = torch.bincount(seg.assignment[seg.assignment >= 0], minlength=3)
    assert (counts > 100).all()
    f = model.features.detach()
    means = torch.stack([f[seg.assignment == k].mean(0) for k in range(3)])
    means = torch.nn.functional.normalize(means, dim=-1)
    off_diagonal = (means @ means.T)[~torch.eye(3, dtype=torch.bool)]
    assert off_diagonal.abs().max() < 0.3


def test_camera_bank_renders_each_belief_view_once_and_as_a_fresh_render_would(views):
    config = load_preset("dreamgrasp_builtin_fast", {"prior": {"camera_bank": 4}})
    ws = Workspace.from_any(SHELF_WORKSPACE)
    prior = ShelfPrior(config.prior, views, ws, "auto", torch.Generator().manual_seed(0))
    prior.update()
    belief = prior.beliefs[1]
    calls = []
    render = prior._belief_render
    prior._belief_render = lambda b, cams, dev: calls.append(len(cams.viewmats)) or render(b, cams, dev)
    for _ in range(10):
        cams, target = prior._targets([belief], belief, 2, "cpu")
        fresh = render([belief], cams, "cpu")
        torch.testing.assert_close(target.alpha, fresh.alpha)
        torch.testing.assert_close(target.depth, fresh.depth)
    assert sum(calls) == 4  # the bank's four cameras, each rendered once


def test_belief_init_short_schedule_with_coarse_to_fine_and_a_plateau_segments_every_instance(scene):
    config = load_preset(
        "dreamgrasp_builtin_fast",
        {
            "resolution": 96,
            "model": {"init": "belief", "init_opacity": 0.5, "num_gaussians": 4000},
            "prior": {"start": 0, "camera_bank": 8},
            "coarse": {
                "iterations": 60,
                "low_resolution": 48,
                "low_resolution_until": 30,
                "feature_losses_start": 10,
                "render_ramp_begin": 5,
                "render_ramp_end": 20,
                "plateau_window": 10,
                "plateau_min_iterations": 40,
            },
            "strategy": {"densify_stop": 0},
            "refine": {"iterations": 20, "dbscan_every": 10},
        },
    )
    result = reconstruct(scene, LABELS, SHELF_WORKSPACE, config, progress=False)
    assert 40 <= result.coarse.iterations <= 60 and result.refine.iterations == 20
    assert result.cpu_timings["total"] > 0 and set(result.cpu_timings) == set(result.timings)
    v = result.views
    W, H = v.size
    ids = render_instance_masks(result.instances, v.K, v.viewmats, W, H, "auto")
    ious = {
        (view, k): mask_iou(ids[view].numpy() == k, v.masks[view].numpy() == k)
        for view in range(v.count)
        for k in LABELS
    }
    # The refinement pulls each instance toward its rotational belief, which the box is not (300 + 300
    # iterations of dreamgrasp_builtin_fast leave it at 0.76 in view 0; this schedule without refinement 0.86).
    assert min(ious.values()) > 0.6 and np.mean(list(ious.values())) > 0.8, ious
    assert all(not inst.lost for inst in result.instances)
