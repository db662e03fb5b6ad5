"""The recognition benchmark's ruler: metric functions with known answers, oracle and shifted rows,
and reconstruction-based perception on an env scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from recon.metrics import depth_accuracy, instance_ious, match_instances

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant


def test_depth_accuracy_on_hand_made_maps():
    gt = np.zeros((4, 4))
    gt[:2, :2] = 1.0  # 4 object pixels at 1 m
    pred = np.zeros((4, 4))
    pred[0, 0] = 1.03  # within 5 %
    pred[0, 1] = 1.08  # within 10 % only
    pred[1, 0] = 0.0  # missed
    pred[1, 1] = 1.5  # far off
    pred[3, 3] = 1.0  # predicted where nothing is
    assert depth_accuracy(pred, gt, 0.05) == pytest.approx(1 / 5)
    assert depth_accuracy(pred, gt, 0.10) == pytest.approx(2 / 5)
    assert depth_accuracy(pred, gt, 0.05, relative=False) == pytest.approx(1 / 5)
    assert depth_accuracy(gt, gt, 0.05) == 1.0
    assert depth_accuracy(np.zeros((4, 4)), gt, 0.2) == 0.0  # empty prediction
    assert depth_accuracy(pred, np.zeros((4, 4)), 0.2) == 0.0  # empty ground truth
    assert math.isnan(depth_accuracy(np.zeros((4, 4)), np.zeros((4, 4)), 0.2))
    with pytest.raises(ValueError, match="shape"):
        depth_accuracy(np.zeros((3, 3)), gt, 0.1)


def test_instance_matching_and_iou_when_ids_differ():
    gt = np.zeros((1, 4, 4), int)
    gt[0, :2, :2] = 1
    gt[0, 2:, 2:] = 2
    pred = np.zeros_like(gt)
    pred[0, :2, :2] = 7  # instance 1 under another id
    pred[0, 2:, 3:] = 9  # half of instance 2
    mapping = match_instances(pred, gt)
    assert mapping == {1: 7, 2: 9}
    ious = instance_ious(pred, gt, mapping)
    assert ious[1] == 1.0 and ious[2] == pytest.approx(0.5)
    assert instance_ious(np.zeros_like(gt), gt) == {1: 0.0, 2: 0.0}


def test_oracle_row_scores_one_and_shifted_row_scores_low():
    from agents.evaluation.recon_bench import BenchSettings, run_scene

    s = BenchSettings(image_size=48, azimuths=6, input_size=64)
    oracle = run_scene("oracle", 2, 0, s)[0]
    shifted = run_scene("oracle_shifted", 2, 0, s)[0]
    for key in ("scene_rel_0.05", "inst_rel_0.05", "iou", "scene_abs_0.01m", "inst_abs_0.01m", "f_0.01", "f_0.02"):
        assert oracle[key] > 0.99, (key, oracle[key])
        assert shifted[key] < 0.4, (key, shifted[key])
    assert 0 < oracle["chamfer_mm"] < 2.0  # sampling noise only: the prediction is sampled with other seeds
    assert shifted["chamfer_mm"] > 30.0


def test_cylinder_and_visual_hull_rulers_sit_between_the_oracle_and_the_shifted_row():
    """The cylinders fill the true boxes (close on solids of revolution, not exact); the two-view hull keeps
    its ghosts along the viewing rays and scores far lower on the tight metrics."""
    from agents.evaluation.recon_bench import BenchSettings, run_scene

    s = BenchSettings(image_size=48, azimuths=6)
    cyl = run_scene("oracle_bbox_cylinders", 2, 0, s)[0]
    hull = run_scene("visual_hull", 2, 0, s)[0]
    assert cyl["error"] == "" and hull["error"] == "" and hull["instances"] == 2
    assert 0.5 < cyl["f_0.01"] < 0.999 and 1.0 < cyl["chamfer_mm"] < 10.0
    assert hull["f_0.01"] < cyl["f_0.01"] and hull["chamfer_mm"] > cyl["chamfer_mm"]
    assert hull["scene_abs_0.02m"] < cyl["scene_abs_0.02m"]


def test_surface_scores_on_known_point_sets():
    from recon.metrics import CHAMFER_CAP_M, surface_scores

    rng = np.random.default_rng(0)
    gt = np.c_[rng.uniform(0, 0.1, (4000, 2)), np.zeros(4000)]  # a 10 cm square
    same = surface_scores(gt, gt)
    assert same["chamfer"] == 0.0 and same["f_0.01"] == 1.0
    far = surface_scores(gt + [0.0, 0.0, 0.015], gt)  # lifted 1.5 cm: within 2 cm, not within 1 cm
    assert far["f_0.01"] == 0.0 and far["f_0.02"] > 0.95 and far["chamfer"] == pytest.approx(0.015, abs=1e-3)
    half = surface_scores(gt[gt[:, 0] < 0.05], gt)  # half the square: precision 1, recall 0.6 (x < 6 cm)
    assert half["f_0.01"] == pytest.approx(2 * 0.6 / 1.6, abs=0.03)
    empty = surface_scores(np.zeros((0, 3)), gt)
    assert empty == {"chamfer": CHAMFER_CAP_M, "f_0.01": 0.0, "f_0.02": 0.0}
    assert surface_scores(gt + [1.0, 0, 0], gt)["chamfer"] == CHAMFER_CAP_M  # capped


def test_a_failed_scene_counts_as_zero_in_the_means():
    from agents.evaluation.recon_bench import CHAMFER_CAP_M, METRIC_KEYS, summarize

    good = {
        "preset": "p",
        "source": "mesh",
        "objects": 2,
        "seed": 0,
        "scene_s": 1.0,
        "chamfer_mm": 4.0,
        "f_0.01": 0.8,
        "f_0.02": 0.9,
    } | dict.fromkeys(METRIC_KEYS, 0.8)
    failed = {"preset": "p", "source": "-", "objects": 2, "seed": 1, "error": "RuntimeError: boom"}
    _, table = summarize([good, failed])
    row = table["p/mesh"]
    assert row["scenes"] == 2 and row["failed"] == 1
    assert row["inst_rel_0.05"] == pytest.approx(0.4) and row["f_0.01"] == pytest.approx(0.4)
    assert row["chamfer_mm"] == pytest.approx((4.0 + 1e3 * CHAMFER_CAP_M) / 2)


def test_recon_perception_finds_both_objects_of_a_scene():
    """The fast CGC preset on a 2-object scene (about 20 s)."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.perception import ReconPerception

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=2, image_size=128, object_split="test")
    try:
        obs, info = env.reset(seed=0)
        truth = env.unwrapped.ground_truth()
        scene = ReconPerception("cgc_fast").perceive(obs, info)
    finally:
        env.close()
    assert sorted(scene.instances) == sorted(truth.instances) and scene.lost_ids == []
    for i, inst in scene.instances.items():
        assert inst.label == info["labels"][i]
        # The hull overlaps the true object: it holds the object's centre of volume and a good part
        # of its surface (two front views leave the back open, so not all of it).
        mesh = truth.instances[i].mesh
        assert inst.hull.contains([mesh.bounds.mean(0)])[0], i
        inside = inst.hull.contains(mesh.sample(300, seed=0)).mean()
        assert inside > 0.25, (i, inside)


def test_bench_refuses_bad_input(tmp_path):
    from agents.evaluation.recon_bench import BenchSettings, run_bench

    with pytest.raises(ValueError, match="unknown preset"):
        run_bench("nope", [2], 1, tmp_path / "a", BenchSettings())
    with pytest.raises(ValueError, match="at least 1"):
        run_bench("oracle", [2], 0, tmp_path / "b", BenchSettings())
    (tmp_path / "c").mkdir()
    (tmp_path / "c" / "config.json").write_text('{"kind": "eval"}')
    with pytest.raises(ValueError, match="another run"):
        run_bench("oracle", [2], 1, tmp_path / "c", BenchSettings())


def test_compare_runs_keeps_only_the_scenes_every_run_scored(tmp_path):
    from agents.evaluation.recon_bench import ABS_KEYS, METRIC_KEYS, compare_runs, write_rows

    def rows(preset, scenes, value):
        return [
            {"preset": preset, "source": "mesh", "objects": n, "seed": s, "scene_s": 1.0}
            | dict.fromkeys(METRIC_KEYS + ABS_KEYS, value + 0.01 * s)
            for n, s in scenes
        ]

    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_rows(tmp_path / "a" / "scenes.csv", rows("a", [(2, 0), (2, 1), (3, 0)], 0.5))
    write_rows(tmp_path / "b" / "scenes.csv", rows("b", [(2, 1), (3, 0), (3, 1)], 0.7))
    table, data = compare_runs([tmp_path / "a", tmp_path / "b"])
    assert data["scenes"] == [("easy", 2, 1), ("easy", 3, 0)]  # rows from before the splits are easy scenes
    assert data["a/mesh"]["scenes"] == 2 and data["b/mesh"]["scenes"] == 2
    assert abs(data["a/mesh"]["inst_rel_0.05"] - (0.51 + 0.50) / 2) < 1e-9  # seeds 1 and 0 only
    assert "2 scenes common to all runs" in table
    _, every = compare_runs([tmp_path / "a", tmp_path / "b"], common=False)
    assert every["a/mesh"]["scenes"] == 3
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no scored scenes"):
        compare_runs([tmp_path / "a", tmp_path / "empty"])
    # The same preset twice: from the masks and from RGB alone (its config says so), or two folders of one kind.
    (tmp_path / "a_rgb").mkdir()
    write_rows(tmp_path / "a_rgb" / "scenes.csv", rows("a", [(2, 1), (3, 0)], 0.6))
    (tmp_path / "a_rgb" / "config.json").write_text('{"kind": "recon-bench", "settings": {"obs_mode": "rgb"}}')
    _, both = compare_runs([tmp_path / "a", tmp_path / "a_rgb"])
    assert both["a/mesh"]["scenes"] == 2 and both["a (rgb)/mesh"]["scenes"] == 2
    assert abs(both["a (rgb)/mesh"]["inst_rel_0.05"] - (0.61 + 0.60) / 2) < 1e-9
    (tmp_path / "a2").mkdir()
    write_rows(tmp_path / "a2" / "scenes.csv", rows("a", [(2, 1), (3, 0)], 0.6))
    _, twice = compare_runs([tmp_path / "a", tmp_path / "a2"])
    assert "a [a]/mesh" in twice and "a [a2]/mesh" in twice


def test_visual_hull_row_from_rgb_alone_matches_the_mask_given_row(tmp_path):
    """obs_mode rgb: the hull is carved from the segmenter's masks, and scores like the one from the
    simulator's masks on the same scene; a folder of the mask-given run refuses an rgb run."""
    from agents.evaluation.recon_bench import BenchSettings, run_bench, run_scene

    given = run_scene("visual_hull", 2, 0, BenchSettings(image_size=48, azimuths=6))[0]
    rgb = run_scene("visual_hull", 2, 0, BenchSettings(image_size=48, azimuths=6, obs_mode="rgb"))[0]
    assert rgb["error"] == "" and rgb["instances"] == 2
    assert abs(rgb["iou"] - given["iou"]) < 0.05 and abs(rgb["f_0.02"] - given["f_0.02"]) < 0.05
    run_bench("oracle", [2], 1, tmp_path, BenchSettings(image_size=32, azimuths=4), progress=False)
    with pytest.raises(ValueError, match="another run"):
        run_bench("oracle", [2], 1, tmp_path, BenchSettings(image_size=32, azimuths=4, obs_mode="rgb"))
    with pytest.raises(ValueError, match="unknown obs_mode 'depth'"):
        run_bench("oracle", [2], 1, tmp_path / "x", BenchSettings(obs_mode="depth"))


def test_a_scenes_csv_from_before_the_status_column_is_migrated_on_read(tmp_path):
    """Old rows marked a failed scene with source "-": they read with status failed (and no source), count as
    failed in the means, and a resume rewrites the file with today's header."""
    import csv

    from agents.evaluation.bench.rows import OLD_FIELDS, SCENES
    from agents.evaluation.recon_bench import METRIC_KEYS, ROW_FIELDS, read_rows, summarize

    path = tmp_path / "scenes.csv"
    good = {"preset": "p", "source": "mesh", "split": "easy", "objects": 2, "seed": 0} | dict.fromkeys(METRIC_KEYS, 0.8)
    failed = {"preset": "p", "source": "-", "split": "easy", "objects": 2, "seed": 1, "error": "RuntimeError: boom"}
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(OLD_FIELDS), extrasaction="ignore")
        w.writeheader()
        w.writerows([good, failed])
    rows = read_rows(path)
    assert [(r["status"], r["source"]) for r in rows] == [("ok", "mesh"), ("failed", "")]
    assert summarize(rows)[1]["p/mesh"]["failed"] == 1
    assert [r["status"] for r in SCENES.repair(path)] == ["ok", "failed"]
    assert next(csv.reader(path.open())) == ROW_FIELDS and read_rows(path) == rows
