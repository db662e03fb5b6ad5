"""Priors: Zero123 and text SDS from tiny local diffusers folders, the intrinsics crop, the built-in
shelf prior on a symmetric object, DBSCAN outlier removal and the refinement stage."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from recon import load_preset, reconstruct
from recon.cameras import look_at_viewmat
from recon.config import DiffusionConfig
from recon.synthetic import SHELF_WORKSPACE, Primitive, camera_intrinsics, front_views, render_primitives
from recon.views import Workspace, make_views

pytest.importorskip("diffusers")
pytest.importorskip("transformers")

LABELS = {1: "sphere", 2: "box", 3: "cylinder"}


# numerics: outcome-sensitive, run again under a second CPU variant (.ci/run); one_thread: conftest.py
pytestmark = [pytest.mark.numerics, pytest.mark.usefixtures("one_thread")]


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    from recon.priors.random_weights import build_text_sd, build_zero123

    root = tmp_path_factory.mktemp("weights")
    return {
        "zero123": build_zero123(root / "zero123"),
        "sd": build_text_sd(root / "sd"),
        "cc": build_zero123(root / "zero123_cc", projection_name="cc_projection"),
    }


@pytest.fixture(scope="module")
def views():
    from recon.synthetic import demo_primitives

    scene = front_views(demo_primitives(), size=64)
    v, _ = make_views({k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}, LABELS)
    return v


# The guidance runs the CFG branches as one batch, the tests one at a time: float32 GEMMs and convolutions
# blocked for another batch size (or another CPU's kernels) round apart by a few ulps of each branch's largest
# output; 64 leaves a margin of ten over the worst seen (AVX2, AVX-512 and the default kernels).
UNET_ULPS = 64


def _cfg_atol(branch_max: float, scale: float) -> float:
    """Absolute tolerance of eps_hat = uncond + scale (cond - uncond) recomputed with another batch layout:
    each branch's rounding is amplified by up to 1 + 2 scale. A wrong recipe is off by O(branch_max)."""
    return (1 + 2 * scale) * UNET_ULPS * torch.finfo(torch.float32).eps * branch_max


def _check_sds(result, latents_fn, image, expected_eps_hat, atol: float):
    """dL/dimage == VJP of the encoder with w(t) (eps_hat - eps) / B, and eps_hat as recomputed (to `atol`)."""
    assert torch.isfinite(image.grad).all() and image.grad.abs().sum() > 0
    assert atol < 0.01 * float(expected_eps_hat.abs().max()), "the tolerance must stay far below the signal"
    torch.testing.assert_close(result.eps_hat, expected_eps_hat, rtol=0, atol=atol)
    grad = result.weight * (expected_eps_hat - result.noise)
    torch.testing.assert_close(result.grad, grad, rtol=0, atol=float(result.weight) * atol)
    x = image.detach().clone().requires_grad_(True)
    (vjp,) = torch.autograd.grad(latents_fn(x), x, grad_outputs=grad / x.shape[0])
    torch.testing.assert_close(image.grad, vjp, rtol=1e-3, atol=1e-4 * float(vjp.abs().max()))


def test_zero123_sds_gradient_is_the_weighted_noise_residual_through_the_encoder(weights, views):
    from recon.priors.zero123 import Zero123Guidance, camera_embedding, reference_weights

    cfg = DiffusionConfig(resolution=32)
    g = Zero123Guidance.load(
        weights["zero123"], views, Workspace.from_any(SHELF_WORKSPACE), cfg, "torch", torch.Generator().manual_seed(0)
    )
    assert len(g.references) == 2 and g.references[0].latent.shape == (1, 4, 16, 16)
    _, _, novel, direction = g.novel_camera()
    image = torch.rand(1, 3, 32, 32, generator=torch.Generator().manual_seed(1)).requires_grad_(True)
    noise = torch.randn(1, 4, 16, 16, generator=torch.Generator().manual_seed(2))
    result, latents = g.sds_image(image, novel, direction, step=250, noise=noise)
    result.loss.backward()
    assert result.t < 979  # the schedule has moved on from t_max by call 250
    # eps_hat recomputed from the documented recipe: both references, CFG 3 by zeroing both conditions
    d = g.diffusion
    z_t = d.alphas_cumprod[result.t].sqrt() * latents.detach() + (1 - d.alphas_cumprod[result.t]).sqrt() * noise
    w = reference_weights(direction, np.stack([r.direction for r in g.references]))
    assert np.isclose(np.linalg.norm(w), 1.0)
    total, branch_max = torch.zeros_like(noise), 0.0
    for w_j, ref in zip(w, g.references, strict=True):
        T = camera_embedding(novel, ref.camera, "zero123")[None]
        token = g.projection(torch.cat([ref.embedding, T], -1))[:, None]
        ts = torch.tensor([result.t])
        with torch.no_grad():
            cond = d.unet(torch.cat([z_t, ref.latent], 1), ts, encoder_hidden_states=token).sample
            uncond = d.unet(
                torch.cat([z_t, torch.zeros_like(ref.latent)], 1), ts, encoder_hidden_states=torch.zeros_like(token)
            ).sample
        total += float(w_j) * (uncond + 3.0 * (cond - uncond))
        branch_max = max(branch_max, float(w_j) * float(torch.maximum(cond.abs(), uncond.abs()).max()))
    # the summed gradient is sum_j w_j w(t) (eps_hat_j - eps): compare per unit of reference weight
    result.eps_hat, result.grad = total / w.sum(), result.grad / w.sum()
    image.grad /= w.sum()
    _check_sds(result, d.encode, image, total / w.sum(), len(w) * _cfg_atol(branch_max, 3.0) / float(w.sum()))


def test_stable_zero123_camera_puts_the_reference_polar_fourth():
    from recon.priors.zero123 import camera_embedding

    novel, ref = (1.0, 0.5, 2.0), (1.2, 0.1, 1.5)
    plain, stable = camera_embedding(novel, ref, "zero123"), camera_embedding(novel, ref, "stable")
    torch.testing.assert_close(plain, torch.tensor([-0.2, np.sin(0.4), np.cos(0.4), 0.5], dtype=torch.float32))
    assert stable[3].item() == pytest.approx(1.2) and torch.equal(plain[:3], stable[:3])
    with pytest.raises(ValueError, match="zero123_variant"):
        camera_embedding(novel, ref, "xl")


def test_community_cc_projection_folder_loads_the_same(weights, views):
    from recon.priors.zero123 import Zero123Guidance

    g = Zero123Guidance.load(
        weights["cc"],
        views,
        Workspace.from_any(SHELF_WORKSPACE),
        DiffusionConfig(resolution=32),
        "torch",
        torch.Generator().manual_seed(0),
    )
    assert g.projection.proj.in_features == 20 and g.projection.proj.out_features == 16


def test_text_sds_gradient_and_offline_tokenizer(weights):
    from recon.priors.text import TextGuidance

    g = TextGuidance.load(weights["sd"], DiffusionConfig(resolution=32), "torch", torch.Generator().manual_seed(0))
    assert g.tokenizer.model_max_length == 16  # capped at the text model's position embeddings
    assert g.prompt("mug") == "an image of a single mug"
    image = torch.rand(2, 3, 32, 32, generator=torch.Generator().manual_seed(3)).requires_grad_(True)
    noise = torch.randn(2, 4, 16, 16, generator=torch.Generator().manual_seed(4))
    result, latents = g.sds_image(image, "mug", step=0, noise=noise)
    result.loss.backward()
    d = g.diffusion
    z_t = d.alphas_cumprod[result.t].sqrt() * latents.detach() + (1 - d.alphas_cumprod[result.t]).sqrt() * noise
    tok = g.tokenizer(["an image of a single mug", ""], padding="max_length", max_length=16, return_tensors="pt")
    with torch.no_grad():
        hidden = g.text_encoder(input_ids=tok.input_ids).last_hidden_state
        ts = torch.tensor([result.t] * 2)
        cond = d.unet(z_t, ts, encoder_hidden_states=hidden[:1].expand(2, -1, -1)).sample
        uncond = d.unet(z_t, ts, encoder_hidden_states=hidden[1:].expand(2, -1, -1)).sample
    branch_max = float(torch.maximum(cond.abs(), uncond.abs()).max())
    _check_sds(result, d.encode, image, uncond + 10.0 * (cond - uncond), _cfg_atol(branch_max, 10.0))


def test_presets_that_need_weights_name_the_missing_folder(views, tmp_path, monkeypatch):
    from recon.priors.sds import MissingWeightsError

    monkeypatch.delenv("DREAMGRASP_ZERO123", raising=False)
    scene = {
        "rgb": views.rgb.numpy(),
        "masks": views.masks.numpy(),
        "K": views.K.numpy(),
        "cam2world": views.cam2world.numpy(),
    }
    with pytest.raises(MissingWeightsError, match=r"diffusion.zero123_path.*\$DREAMGRASP_ZERO123(.|\n)*unet/"):
        reconstruct(scene, LABELS, SHELF_WORKSPACE, "dreamgrasp_fast", progress=False)
    (tmp_path / "unet").mkdir()
    (tmp_path / "model_index.json").write_text("{}")
    with pytest.raises(MissingWeightsError, match="lacks vae/, image_encoder/"):
        reconstruct(
            scene,
            LABELS,
            SHELF_WORKSPACE,
            load_preset("zero123star_fast", {"diffusion": {"zero123_path": str(tmp_path)}}),
            progress=False,
        )


def test_dreamgrasp_preset_runs_end_to_end_on_tiny_weights(weights, views):
    """Zero123 in both stages and text SDS per instance, through `reconstruct`, with the real loaders."""
    scene = {
        "rgb": views.rgb.numpy(),
        "masks": views.masks.numpy(),
        "K": views.K.numpy(),
        "cam2world": views.cam2world.numpy(),
    }
    config = load_preset(
        "dreamgrasp_fast",
        {
            "resolution": 64,
            "model": {"num_gaussians": 600},
            "coarse": {"iterations": 4, "feature_losses_start": 2},
            "refine": {"iterations": 3, "dbscan_every": 2},
            "segmentation": {"similarity_threshold": -1.0, "min_opacity": 0.0},  # 4 iterations train no features
            "diffusion": {"zero123_path": str(weights["zero123"]), "text_path": str(weights["sd"]), "resolution": 32},
        },
    )
    result = reconstruct(scene, LABELS, SHELF_WORKSPACE, config, progress=False)
    summary = result.summary()
    assert summary["guidance"] == "zero123" and summary["instance_guidance"] == "text"
    assert {"guidance", "instance_render"} <= set(summary["refine_history"][-1])
    assert np.isfinite(summary["refine_history"][-1]["guidance"])
    assert summary["priors"]["scene"]["variant"] == "zero123"
    assert summary["priors"]["instance"]["prompts"]["1"] == "an image of a single sphere"


def test_sds_timesteps_anneal_over_each_stage_they_run_in(weights, views):
    """The t schedule runs from t_max to t_min within each stage (issue 16): indexed by the global step over
    1000 calls, the refinement after a 1000-iteration coarse stage ran at t_min throughout."""
    scene = {
        "rgb": views.rgb.numpy(),
        "masks": views.masks.numpy(),
        "K": views.K.numpy(),
        "cam2world": views.cam2world.numpy(),
    }
    config = load_preset(
        "dreamgrasp_fast",
        {
            "resolution": 64,
            "model": {"num_gaussians": 400},
            "coarse": {"iterations": 3, "feature_losses_start": 1},
            "refine": {"iterations": 6, "dbscan_every": 100},
            "segmentation": {"similarity_threshold": -1.0, "min_opacity": 0.0},
            "diffusion": {
                "zero123_path": str(weights["zero123"]),
                "text_path": str(weights["sd"]),
                "resolution": 32,
                "schedule_steps": 3,
                "t_min": 0.1,
                "t_max": 0.9,
            },  # the global schedule ends in the coarse stage
        },
    )
    priors = reconstruct(scene, LABELS, SHELF_WORKSPACE, config, progress=False).priors
    t_max, t_min = round(0.9 * 999), round(0.1 * 999)
    assert priors["scene"]["timesteps"]["coarse"] == [t_max, t_min, 3]
    assert priors["scene"]["timesteps"]["refine"] == [t_max, t_min, 6]
    first, last, calls = priors["instance"]["timesteps"]["refine"]  # text SDS: one call per instance and iteration
    assert (first, last) == (t_max, t_min) and calls % 6 == 0 and calls > 0


# -- the intrinsics crop ------------------------------------------------------------------------------
def test_crop_to_zero123_camera_maps_pixels_to_the_same_rays():
    from recon.priors.zero123 import crop_to_intrinsics, zero123_intrinsics

    W, H = 160, 120
    K = np.array([[110.0, 0, 83.0], [0, 112.0, 58.0], [0, 0, 1]])
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    coords = torch.tensor(np.stack([u, v]), dtype=torch.float32)  # each pixel holds its own coordinates
    size = 48
    K_new = zero123_intrinsics(size, 20.0)
    for centre in (None, (95.0, 40.0)):
        cropped = crop_to_intrinsics(coords, K, K_new, size, centre)
        cx, cy = (K[0, 2], K[1, 2]) if centre is None else centre
        for i, j in ((0, 0), (10, 37), (47, 47), (24, 24)):
            # the ray through the new camera's pixel centre (j, i), seen by the real camera
            x = (j + 0.5 - K_new[0, 2]) / K_new[0, 0]
            y = (i + 0.5 - K_new[1, 2]) / K_new[1, 1]
            expected = (K[0, 0] * x + cx, K[1, 1] * y + cy)
            assert cropped[0, i, j].item() == pytest.approx(expected[0], abs=1e-3)
            assert cropped[1, i, j].item() == pytest.approx(expected[1], abs=1e-3)
    # the same pose with both intrinsics: a 3D point lands on corresponding pixels
    point = np.array([0.03, -0.02, 0.6])
    p_real, p_new = K @ point / point[2], K_new @ point / point[2]
    cropped = crop_to_intrinsics(coords, K, K_new, size)
    j, i = int(p_new[0]), int(p_new[1])
    assert abs(cropped[0, i, j].item() - p_real[0]) < K[0, 0] / K_new[0, 0]  # within one new pixel
    assert abs(cropped[1, i, j].item() - p_real[1]) < K[1, 1] / K_new[1, 1]


# -- the built-in shelf prior ----------------------------------------------------------------------
def _back_depth_accuracy(model, prims) -> float:
    """Fraction of object pixels, seen from behind and the sides, within 5 % of the true depth."""
    from recon.render import render_model

    K = camera_intrinsics(64, 50.0)
    target = np.array([0.66, 0.0, 0.22])
    scores = []
    for eye in (np.array([1.2, 0.0, 0.40]), np.array([0.66, 0.5, 0.3]), np.array([0.66, -0.5, 0.3])):
        vm = look_at_viewmat(eye, target)
        _, ids, depth = render_primitives(prims, K, np.linalg.inv(vm), 64, 64)
        with torch.no_grad():
            out = render_model(
                model,
                torch.tensor(vm[None], dtype=torch.float32),
                torch.tensor(K[None], dtype=torch.float32),
                64,
                64,
                "auto",
                features=False,
            )
        d = torch.where(out.alpha[0] > 0.5, out.depth[0], torch.zeros(64, 64)).numpy()
        gt = np.where(ids > 0, depth, 0.0)
        ok = (gt > 0) & (d > 0) & (np.abs(d - gt) < 0.05 * np.maximum(gt, 1e-6))
        scores.append(ok.sum() / ((gt > 0) | (d > 0)).sum())
    return float(np.mean(scores))


def test_builtin_prior_brings_the_unseen_back_of_a_symmetric_object_closer_to_the_truth():
    """A cylinder seen from the front only: without a prior its back is the visual hull's long wedge."""
    prims = [Primitive("cylinder", (0.66, 0.0, 0.215), (0.035, 0.055), (0.2, 0.4, 0.85))]
    scene = front_views(prims, size=96)
    inputs = {k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}
    small = {
        "resolution": 96,
        "model": {"num_gaussians": 3000},
        "coarse": {"iterations": 120},
        "strategy": {"densify_start": 30, "densify_stop": 90, "densify_every": 30},
    }
    plain = reconstruct(inputs, {1: "can"}, SHELF_WORKSPACE, load_preset("cgc_fast", small), progress=False)
    prior = reconstruct(
        inputs, {1: "can"}, SHELF_WORKSPACE, load_preset("zero123star_builtin_fast", small), progress=False
    )
    a_plain, a_prior = _back_depth_accuracy(plain.model, prims), _back_depth_accuracy(prior.model, prims)
    assert prior.guidance == "builtin" and prior.priors["scene"]["beliefs"][0]["kind"] == "rotational"
    belief = prior.priors["scene"]["beliefs"][0]
    assert np.allclose(belief["axis_xy"], [0.66, 0.0], atol=0.012)  # the axis is found from the silhouettes
    assert a_prior > a_plain + 0.15, (a_plain, a_prior)


def test_belief_of_a_cylinder_matches_its_radius_and_rests_on_the_board():
    from recon.config import PriorConfig
    from recon.priors.beliefs import silhouette_beliefs

    prims = [Primitive("cylinder", (0.70, 0.05, 0.21), (0.03, 0.05), (0.8, 0.2, 0.2))]
    scene = front_views(prims, size=128)
    v, _ = make_views({k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}, {1: "can"})
    (belief,) = silhouette_beliefs(v, Workspace.from_any(SHELF_WORKSPACE), 0.16, PriorConfig()).values()
    radial = np.hypot(belief.points[:, 0] - belief.axis_xy[0], belief.points[:, 1] - belief.axis_xy[1])
    side = belief.points[:, 2] < belief.upper[2] - 0.01
    assert np.median(radial[side]) == pytest.approx(0.03, abs=0.004)
    assert belief.lower[2] == pytest.approx(0.16, abs=0.006) and belief.upper[2] == pytest.approx(0.26, abs=0.012)


# -- DBSCAN and refinement ---------------------------------------------------------------------------
def test_belief_axis_stays_inside_the_frames_that_see_the_whole_object():
    """Past a view's frame edge the frame-tolerant region runs on along the other view's rays; its largest
    circle sat there, 4 cm from this cylinder's axis, before the in-frame region was preferred."""
    from recon.config import PriorConfig
    from recon.priors.beliefs import silhouette_beliefs

    prims = [Primitive("cylinder", (0.62, 0.22, 0.21), (0.03, 0.05), (0.8, 0.2, 0.2))]
    scene = front_views(prims, size=96, fov_deg=46.0)
    v, _ = make_views({k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}, {1: "can"})
    (belief,) = silhouette_beliefs(v, Workspace.from_any(SHELF_WORKSPACE), 0.16, PriorConfig()).values()
    assert np.allclose(belief.axis_xy, [0.62, 0.22], atol=0.005), belief.axis_xy


def test_dbscan_keeps_the_object_and_drops_a_detached_cluster():
    from recon.stages.refine import largest_cluster

    rng = np.random.default_rng(0)
    body = rng.normal([0.7, 0.0, 0.22], 0.015, (400, 3))
    stray = rng.normal([0.7, 0.2, 0.3], 0.005, (40, 3))
    keep = largest_cluster(np.concatenate([body, stray]), eps=0.04)
    assert keep[:400].all() and not keep[400:].any()


def test_refinement_removes_a_planted_cluster_and_keeps_instances(views):
    from recon.gaussians import GaussianModel
    from recon.stages.refine import train_refine
    from recon.stages.segment import Segmentation

    config = load_preset("dreamgrasp_builtin_fast", {"refine": {"iterations": 4, "dbscan_every": 2}})
    rng = torch.Generator().manual_seed(0)
    body = torch.tensor([0.70, 0.09, 0.205]) + 0.012 * torch.randn(300, 3, generator=rng)
    stray = torch.tensor([0.62, -0.2, 0.35]) + 0.004 * torch.randn(20, 3, generator=rng)
    means = torch.cat([body, stray])
    n = len(means)
    quats = torch.zeros(n, 4)
    quats[:, 3] = 1
    model = GaussianModel(
        means, torch.full((n, 3), -5.0), quats, torch.zeros(n), torch.zeros(n, 3), torch.randn(n, 4, generator=rng)
    )
    seg = Segmentation(
        [1], {1: "sphere"}, torch.ones(1, 4) / 2, torch.zeros(n, dtype=torch.long), [{1: 1}, {1: 1}], [[], []]
    )
    refined, instance, result = train_refine(model, seg, views, config, progress=False)
    kept = refined.means.detach()
    assert len(kept) == 300 and (torch.linalg.norm(kept - torch.tensor([0.62, -0.2, 0.35]), dim=1) > 0.05).all()
    assert result.outlier_removal[0]["removed"][1] == 20 and (instance == 0).all()
    assert "instance_render" in result.history[-1]


def test_two_objects_one_behind_the_other_leave_no_mass_in_the_hull_ghosts():
    """Two views of two objects make four hull regions; two are ghosts (one view sees A, the other B)."""
    from recon.config import PriorConfig
    from recon.priors.beliefs import silhouette_beliefs

    truth = {1: (0.62, 0.03), 2: (0.80, -0.03)}
    prims = [
        Primitive("cylinder", (*truth[i], 0.21), (0.028, 0.05), c)
        for i, c in ((1, (0.8, 0.2, 0.2)), (2, (0.2, 0.7, 0.3)))
    ]
    scene = front_views(prims, size=96)
    inputs = {k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}
    v, _ = make_views(inputs, {1: "a", 2: "b"})
    beliefs = silhouette_beliefs(v, Workspace.from_any(SHELF_WORKSPACE), 0.16, PriorConfig())
    assert sorted(beliefs) == [1, 2]
    for i, belief in beliefs.items():
        assert np.allclose(belief.axis_xy, truth[i], atol=0.012), (i, belief.axis_xy)
    small = {
        "resolution": 96,
        "model": {"num_gaussians": 3000},
        "coarse": {"iterations": 120},
        "strategy": {"densify_start": 30, "densify_stop": 90, "densify_every": 30},
    }

    def far_mass(preset: str) -> float:
        r = reconstruct(inputs, {1: "a", 2: "b"}, SHELF_WORKSPACE, load_preset(preset, small), progress=False)
        m, o = r.model.means.detach().numpy(), r.model.opacities.detach().numpy()
        d = np.min([np.hypot(m[:, 0] - x, m[:, 1] - y) - 0.028 for x, y in truth.values()], axis=0)
        return float(o[d > 0.03].sum() / o.sum())

    plain, prior = far_mass("cgc_fast"), far_mass("zero123star_builtin_fast")
    assert prior < 0.01 and prior < plain / 3, (plain, prior)


def test_a_lost_instance_falls_back_to_the_carved_hull(monkeypatch):
    """When segmentation keeps no Gaussian of an instance, its carved two-view hull stands in (flagged), not a
    made-up solid: it holds the whole true cylinder and reaches past its back, where the views could not see."""
    prims = [Primitive("cylinder", (0.66, 0.0, 0.215), (0.035, 0.055), (0.2, 0.4, 0.85))]
    scene = front_views(prims, size=64)
    inputs = {k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}
    cfg = load_preset(
        "zero123star_builtin_fast",
        {
            "resolution": 64,
            "model": {"num_gaussians": 500},
            "coarse": {"iterations": 3},
            "segmentation": {"min_opacity": 1.0},
        },
    )
    result = reconstruct(inputs, {1: "can"}, SHELF_WORKSPACE, cfg, progress=False)
    (inst,) = result.instances
    assert len(inst.gaussians) == 0 and inst.from_prior and not inst.lost
    rim = np.array([[0.66 + 0.033 * np.cos(a), 0.033 * np.sin(a), 0.215] for a in np.linspace(0, 2 * np.pi, 12)])
    assert inst.mesh.contains(rim).mean() >= 0.9  # the cylinder's mid-height rim, 2 mm in from its surface
    assert inst.mesh.bounds[1, 0] > 0.66 + 0.035 + 0.01  # the hull runs on behind the object
    assert result.summary()["instances"][0]["from_prior"] is True
    plain = reconstruct(
        inputs,
        {1: "can"},
        SHELF_WORKSPACE,
        load_preset(
            "cgc_fast",
            {
                "resolution": 64,
                "model": {"num_gaussians": 500},
                "coarse": {"iterations": 3},
                "segmentation": {"min_opacity": 1.0},
            },
        ),
        progress=False,
    )
    assert plain.instances[0].lost and not plain.instances[0].from_prior


def test_the_auto_prior_keeps_a_solid_of_revolution_for_a_can_and_a_box_for_a_long_pack():
    """The built-in prior proposes a solid of revolution and a box per instance and keeps the disc unless its
    silhouettes leave the masks uncovered: a can stays rotational; a pack lying with its 12 cm length toward the
    cameras (4 cm wide, 6 cm high) is no disc and becomes a box, much closer to the true surface."""
    import dataclasses

    import trimesh

    from recon.config import PriorConfig
    from recon.metrics import surface_samples, surface_scores
    from recon.priors.beliefs import silhouette_beliefs

    half, centre = np.array([0.06, 0.02, 0.03]), np.array([0.68, 0.08, 0.19])
    prims = [
        Primitive("cylinder", (0.62, -0.1, 0.215), (0.03, 0.055), (0.2, 0.4, 0.85)),
        Primitive("box", tuple(centre), tuple(half), (0.8, 0.3, 0.2)),
    ]
    views, _ = make_views(front_views(prims, size=128), {1: "can", 2: "pack"})
    ws = Workspace.from_any(SHELF_WORKSPACE)
    beliefs = silhouette_beliefs(views, ws, 0.16, PriorConfig())
    assert beliefs[1].kind == "rotational" and beliefs[2].kind == "box", {i: b.as_dict() for i, b in beliefs.items()}
    assert beliefs[2].coverage["box"] > beliefs[2].coverage["rotational"] + 0.1
    truth = trimesh.creation.box(extents=2 * half)
    truth.apply_translation(centre)
    truth_pts = surface_samples(truth, seed=1)
    forced = silhouette_beliefs(views, ws, 0.16, dataclasses.replace(PriorConfig(), symmetry="rotational"))
    f_box = surface_scores(beliefs[2].points, truth_pts)["f_0.01"]
    f_disc = surface_scores(forced[2].points, truth_pts)["f_0.01"]
    assert forced[2].kind == "rotational" and f_box > f_disc + 0.2, (f_box, f_disc)


def test_a_can_partly_hidden_behind_another_is_fitted_where_it_stands():
    """A can partly hidden behind another in one view: the view's hull region admits the occluder's pixels as
    possibly the hidden can (prior.occlusion_aware), so the fitted solid is the can, not the sliver both views see
    of it (belief F@1cm on three such placements, on against off, with auto and with the disc alone)."""
    import dataclasses

    import trimesh

    from recon.config import PriorConfig
    from recon.metrics import surface_samples, surface_scores
    from recon.priors.beliefs import silhouette_beliefs

    ws = Workspace.from_any(SHELF_WORKSPACE)
    scores = {(symmetry, on): [] for symmetry in ("auto", "rotational") for on in (True, False)}
    for rear in ((0.74, 0.04), (0.70, 0.06), (0.78, 0.02)):
        prims = [
            Primitive("cylinder", (0.60, 0.03, 0.24), (0.03, 0.08), (0.2, 0.4, 0.85)),
            Primitive("cylinder", (*rear, 0.215), (0.03, 0.055), (0.8, 0.3, 0.2)),
        ]
        views, _ = make_views(front_views(prims, size=128), {1: "front", 2: "rear"})
        truth = trimesh.creation.cylinder(radius=0.03, height=0.11, sections=48)
        truth.apply_translation((*rear, 0.215))
        pts = surface_samples(truth, seed=1)
        for on in (True, False):
            for symmetry in ("auto", "rotational"):  # the default, and the region alone under one hypothesis
                cfg = dataclasses.replace(PriorConfig(), occlusion_aware=on, symmetry=symmetry)
                b = silhouette_beliefs(views, ws, 0.16, cfg)
                scores[symmetry, on].append(surface_scores(b[2].points, pts)["f_0.01"] if 2 in b else 0.0)
    for symmetry in ("auto", "rotational"):
        assert np.mean(scores[symmetry, True]) > 0.7 and np.mean(scores[symmetry, False]) < 0.4, scores


def test_shapes_the_views_allow_but_auto_did_not_keep_reach_the_planning_hull():
    """A 10 x 4 x 6 cm pack lying with its length toward the cameras: auto keeps the box, and the disc, whose
    silhouettes cover within AUTO_PLAUSIBLE of the box's, stays an alternative (as for a half-hidden round
    bottle); the 12 cm pack of the test above leaves its disc further behind, and so none. The reconstruction
    hands the alternative's samples on, and the agent's planning hull holds both shapes."""
    import trimesh

    from agents.perception.visibility import with_alternatives
    from recon.config import PriorConfig
    from recon.pipeline import _alternative_points
    from recon.priors.beliefs import AUTO_PLAUSIBLE, silhouette_beliefs

    ws = Workspace.from_any(SHELF_WORKSPACE)

    def belief(half: tuple[float, float, float]):
        prims = [Primitive("box", (0.68, 0.08, 0.16 + half[2]), half, (0.8, 0.3, 0.2))]
        views, _ = make_views(front_views(prims, size=128), {1: "pack"})
        (b,) = silhouette_beliefs(views, ws, 0.16, PriorConfig()).values()
        return b

    long_pack = belief((0.06, 0.02, 0.03))
    assert long_pack.kind == "box" and long_pack.coverage["rotational"] < long_pack.coverage["box"] - AUTO_PLAUSIBLE
    assert long_pack.alternatives is None and _alternative_points({1: long_pack}, 1) is None
    pack = belief((0.05, 0.02, 0.03))
    assert pack.kind == "box" and pack.coverage["rotational"] >= pack.coverage["box"] - AUTO_PLAUSIBLE, pack.coverage
    assert list(pack.alternatives) == ["rotational"] and pack.as_dict()["alternatives"] == ["rotational"]
    alt = _alternative_points({1: pack}, 1)
    assert alt is not None and len(alt) == len(pack.alternatives["rotational"])
    hull = trimesh.convex.convex_hull(pack.points)
    assert (trimesh.proximity.signed_distance(hull, alt) < -0.002).mean() > 0.05  # the disc pokes out of the box
    grown = with_alternatives(hull, alt)
    assert grown.volume > hull.volume * 1.05 and with_alternatives(hull, None) is hull


def test_auto_takes_the_box_for_a_flat_bottle_that_a_disc_nearly_covers():
    """Hard split, 4 objects, seed 5: flat_bottle/04 stands with its 4.6 cm side to the cameras, so a disc covers
    0.97 of its masks (over AUTO_KEEP) and the box all of them; auto takes the box (AUTO_BOX_FULL, AUTO_BOX_MARGIN),
    whose surface is much closer to the truth (belief F@1cm 0.90 against 0.68 on this machine)."""
    import dataclasses

    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.perception import recon_input
    from recon.config import load_preset
    from recon.metrics import surface_samples, surface_scores
    from recon.priors.beliefs import silhouette_beliefs

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=4, object_split="hard")
    try:
        obs, info = env.reset(seed=5)
        truth = env.unwrapped.ground_truth().meshes()
    finally:
        env.close()
    source = next(i for i, name in info["instances"].items() if name == "flat_bottle/04")
    given = recon_input(obs, info)
    canonical = next(i for i in given.source_ids if given.source_id(i) == source)
    ws = Workspace.from_any(given.workspace)
    cfg = load_preset("dreamgrasp_builtin_fast")
    views = make_views(given.views, given.labels)[0].resized(cfg.resolution)
    auto = silhouette_beliefs(views, ws, float(ws.lower[2]), cfg.prior)[canonical]
    disc = silhouette_beliefs(views, ws, float(ws.lower[2]), dataclasses.replace(cfg.prior, symmetry="rotational"))
    pts = surface_samples(truth[source], seed=source)
    assert auto.kind == "box" and auto.coverage["rotational"] >= 0.9, auto.coverage
    f_box, f_disc = (surface_scores(b.points, pts)["f_0.01"] for b in (auto, disc[canonical]))
    assert f_box > f_disc + 0.1, (f_box, f_disc)
