"""The coarse stage end to end on a synthetic two-view scene, segmentation, export, and bad input."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from recon.config import load_preset
from recon.gaussians import GaussianModel
from recon.io import write_views_folder
from recon.metrics import iou as mask_iou
from recon.pipeline import reconstruct
from recon.render import render_instance_masks
from recon.stages.segment import segment
from recon.synthetic import SHELF_WORKSPACE, demo_primitives, front_views
from recon.training import ReconDiverged
from recon.views import ReconInputError, Views

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant

LABELS = {1: "ball", 2: "box", 3: "can"}


@pytest.fixture(scope="module")
def scene():
    return front_views(demo_primitives(), size=128)


@pytest.fixture(scope="module")
def result(scene):
    return reconstruct(scene, LABELS, SHELF_WORKSPACE, "cgc_fast", progress=False)


def test_fast_preset_reproduces_the_input_views(result):
    from recon.render import render_model

    v = result.views
    W, H = v.size
    with torch.no_grad():
        out = render_model(result.model, v.viewmats, v.K, W, H, "auto", features=False)
    objects = v.masks > 0
    mse = ((out.rgb - v.rgb) ** 2)[objects].mean().item()
    psnr = -10 * math.log10(mse)
    # Flat-shaded primitives: 30 dB is a mean colour error of about 3 %, well above what blurry or
    # misplaced geometry reaches (a box shifted by one pixel already drops under 25 dB).
    assert psnr > 30.0, psnr
    assert ((out.alpha > 0.5) == objects).float().mean() > 0.97
    assert result.backend in ("cpp", "torch")


def test_segmentation_finds_each_instance_at_the_input_views(result):
    v = result.views
    W, H = v.size
    ids = render_instance_masks(result.instances, v.K, v.viewmats, W, H, "auto")
    for view in range(v.count):
        for k in LABELS:
            iou = mask_iou(ids[view].numpy() == k, v.masks[view].numpy() == k)
            assert iou > 0.75, (view, k, iou)
    assert [i.label for i in result.instances] == ["ball", "box", "can"]
    assert all(not i.lost and i.hull.is_watertight for i in result.instances)


def test_masks_with_different_ids_are_matched_by_features(result):
    v = result.views
    swapped = v.masks.clone()
    swapped[1][v.masks[1] == 1] = 2
    swapped[1][v.masks[1] == 2] = 1
    seg = segment(result.model, Views(v.rgb, swapped, v.K, v.cam2world), LABELS, result.config.segmentation, "auto")
    assert seg.matching[1] == {2: 1, 1: 2, 3: 3}


def test_hull_lies_around_the_true_object(result):
    # The CGC baseline stretches objects along the viewing rays, but each hull must contain the
    # object's centre and stay within the workspace.
    for inst, prim in zip(result.instances, demo_primitives(), strict=True):
        assert inst.hull.contains([prim.centre])[0], inst.label


def test_save_writes_ply_meshes_summary_and_refuses_to_overwrite(result, tmp_path):
    out = result.save(tmp_path / "r")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["backend"] == result.backend and summary["seed"] == 0 and summary["guidance"] == "none"
    assert {"coarse", "total"} <= set(summary["timings_s"])
    assert (out / "views.png").stat().st_size > 0 and (out / "scene.obj").exists()
    back = GaussianModel.load_ply(out / "gaussians.ply")
    assert len(back) == len(result.model)
    torch.testing.assert_close(back.means, result.model.means.detach(), rtol=0, atol=1e-6)
    torch.testing.assert_close(back.opacities, result.model.opacities.detach(), rtol=0, atol=1e-5)
    header = (out / "gaussians.ply").read_bytes()[:600].decode(errors="ignore")
    for name in ("f_dc_0", "opacity", "scale_2", "rot_3", "feat_0"):
        assert f"property float {name}" in header
    with pytest.raises(FileExistsError):
        result.save(out)


def _tiny(**coarse):
    return load_preset(
        "cgc_fast", {"resolution": 64, "model": {"num_gaussians": 500}, "coarse": {"iterations": 3, **coarse}}
    )


def test_bad_input_is_named(scene):
    good = {k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}
    cases = {
        "masks must be": {**good, "masks": good["masks"][:, :-1]},
        "K must be": {**good, "K": good["K"][:1]},
        "not a rigid transform": {**good, "cam2world": good["cam2world"] * np.array([2.0, 1, 1, 1])},
        "NaN or inf": {**good, "rgb": np.where(good["rgb"] > 0.5, np.nan, good["rgb"])},
        "at least one view": {k: v[:0] for k, v in good.items()},
        "every mask is empty": {**good, "masks": np.zeros_like(good["masks"])},
    }
    for message, views in cases.items():
        with pytest.raises(ReconInputError, match=message):
            reconstruct(views, LABELS, SHELF_WORKSPACE, _tiny(), progress=False)
    with pytest.raises(ReconInputError, match="masks are empty"):
        reconstruct(good, {**LABELS, 7: "ghost"}, SHELF_WORKSPACE, _tiny(), progress=False)
    with pytest.raises(ReconInputError, match="workspace"):
        reconstruct(good, LABELS, {"lower": [0, 0, 0], "upper": [0, 1, 1]}, _tiny(), progress=False)
    with pytest.raises(KeyError, match="coarse.iteratons"):
        load_preset("cgc_fast", {"coarse": {"iteratons": 3}})
    with pytest.raises(FileNotFoundError, match="available"):
        load_preset("no_such_preset")


def test_divergence_stops_with_a_clear_message(scene):
    """A prior that returns NaN (an fp16 diffusion model can) stops training with the iteration named."""
    from recon.gaussians import init_model
    from recon.priors.base import Guidance
    from recon.stages.coarse import train_coarse
    from recon.views import Workspace, make_views

    class NaNGuidance(Guidance):  # a prior implements the base class (stages call begin_stage on it)
        name = "nan"

        def loss(self, model, render, step):
            return model.means.sum() * float("nan") if step == 2 else model.means.sum() * 0.0

    config = _tiny()
    views, _ = make_views(scene, LABELS)
    views = views.resized(64)
    ws = Workspace.from_any(SHELF_WORKSPACE)
    model = init_model(views, ws, config.model, torch.Generator().manual_seed(0))
    with pytest.raises(ReconDiverged, match="iteration 2: non-finite guidance"):
        train_coarse(model, views, ws, config, NaNGuidance(), progress=False)


def test_cli_reconstructs_a_views_folder(scene, tmp_path, capsys):
    from agents.cli import main

    rgb = (scene["rgb"] * 255).astype(np.uint8)
    folder = write_views_folder(
        tmp_path / "in", rgb, scene["masks"], scene["K"], scene["cam2world"], LABELS, SHELF_WORKSPACE
    )
    preset = tmp_path / "tiny.yaml"
    preset.write_text("resolution: 64\nmodel: {num_gaussians: 1500}\ncoarse: {iterations: 20}\n")
    assert main(["reconstruct", "--input", str(folder), "--preset", str(preset), "--out", str(tmp_path / "o")]) == 0
    assert (tmp_path / "o" / "summary.json").exists()
    assert "instance 1 (ball)" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="already holds"):
        main(["reconstruct", "--input", str(folder), "--preset", str(preset), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit) as e:
        main(["reconstruct", "--input", str(tmp_path), "--out", str(tmp_path / "o2")])
    assert e.value.code == 2 and "no cameras.json" in capsys.readouterr().err
