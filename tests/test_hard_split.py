"""The hard split (issue 16): shapes that are not solids of revolution, objects on their side, textures and
lighting by seed; the easy split's scenes stay as they were."""

from __future__ import annotations

import numpy as np
import pytest

from dreamgrasp_env.objects.library import default_library


def test_the_hard_pool_holds_the_new_shapes_and_the_old_pools_do_not():
    lib = default_library()
    hard = lib.names("hard")
    assert any(n.startswith("box/") for n in hard) and any(n.startswith("flat_bottle/") for n in hard)
    assert "mug/04" in hard and "duck" in hard
    for split in ("train", "test", "all"):
        assert not any(n.split("/")[0] in ("box", "flat_bottle") for n in lib.names(split)), split
    assert lib.names("easy") == lib.names("test")
    with pytest.raises(ValueError, match="split must be one of"):
        lib.names("medium")


@pytest.mark.parametrize("name", ["box/00", "flat_bottle/03"])
def test_packs_and_flat_bottles_are_watertight_and_not_round(name):
    mesh = default_library().mesh(name)
    assert mesh.is_watertight and mesh.is_volume
    z = mesh.bounds[0, 2] + 0.3 * mesh.extents[2]  # through the body, below any shoulder
    ring = mesh.section(plane_origin=[0, 0, z], plane_normal=[0, 0, 1]).vertices[:, :2]
    r = np.linalg.norm(ring - ring.mean(0), axis=1)
    assert r.max() / r.min() > 1.2, (r.min(), r.max())  # corners or a wide and a narrow side: no disc


def test_a_lying_pose_rests_the_object_on_its_side():
    lib = default_library()
    poses = lib.lying_poses("box/00")
    assert poses, "a 17 cm pack can lie on its face"
    lying = lib.posed_asset("box/00", poses[0])
    upright = lib.asset("box/00")
    assert lying.mesh.extents[2] < 0.7 * upright.mesh.extents[2]
    assert np.allclose(lying.mesh.center_mass, 0.0, atol=1e-6)  # still turned about its centre of mass
    assert len(lying.collision_pieces) == len(upright.collision_pieces)


def test_textured_meshes_wrap_without_a_smeared_seam(tmp_path, monkeypatch):
    from dreamgrasp_env.objects.collision import textured_obj_file

    monkeypatch.setenv("DREAMGRASP_CACHE", str(tmp_path))
    path = textured_obj_file(default_library().mesh("bottle/04"))
    vt = np.array(
        [[float(x) for x in line.split()[1:]] for line in path.read_text().splitlines() if line.startswith("vt ")]
    )
    faces = [line for line in path.read_text().splitlines() if line.startswith("f ")]
    assert len(vt) == 3 * len(faces)
    u = vt[:, 0].reshape(-1, 3)
    assert (np.ptp(u, axis=1) < 0.5).all() and u.max() >= 1.0  # the seam's faces run past 1, not back across


def test_a_corrupt_texture_file_is_rewritten(tmp_path, monkeypatch):
    from dreamgrasp_env.objects.textures import procedural_texture, texture_file

    monkeypatch.setenv("DREAMGRASP_CACHE", str(tmp_path))
    img = procedural_texture(np.random.default_rng(3), "label")
    path = texture_file(img)
    path.write_bytes(b"not a png")
    assert texture_file(img) == path and path.read_bytes()[:4] == b"\x89PNG"


@pytest.fixture(scope="module")
def hard_scenes():
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=4, object_split="hard", image_size=96)
    out = [env.reset(seed=s) for s in range(3)]
    env.close()
    return out


def test_hard_scenes_are_textured_lit_by_seed_and_lay_objects_down(hard_scenes):
    poses = [p for _, info in hard_scenes for p in info["hard"]["poses"]]
    assert "lying" in poses and "upright" in poses
    lights = {tuple(info["hard"]["lighting"]["direction"]) for _, info in hard_scenes}
    assert len(lights) == 3
    # Printed objects: the colour varies inside an object's mask (a plain colour varies by shading only).
    spread = []
    for obs, _ in hard_scenes:
        for i in np.unique(obs["masks"][0])[1:]:
            px = obs["rgb"][0][obs["masks"][0] == i].astype(float)
            if len(px) > 80:
                spread.append(np.std(px - px.mean(1, keepdims=True), axis=0).mean())
    assert np.median(spread) > 8.0, spread


def test_easy_scenes_have_no_texture_and_the_default_light():
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from dreamgrasp_env.sim.camera import DEFAULT_LIGHTING

    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=2, object_split="easy", image_size=64)
    obs, info = env.reset(seed=0)
    assert "hard" not in info and env.unwrapped.lighting == DEFAULT_LIGHTING
    env.close()


def test_the_hard_env_passes_gymnasiums_checker():
    import gymnasium as gym
    from gymnasium.utils.env_checker import check_env

    import dreamgrasp_env  # noqa: F401

    env = gym.make("DreamGrasp/TargetRetrieval-v1", num_objects=3, object_split="hard", image_size=48)
    check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_recon_bench_split_all_scores_easy_and_hard_scenes(tmp_path):
    from agents.evaluation.recon_bench import BenchSettings, read_rows, run_bench

    s = BenchSettings(image_size=32, azimuths=4, elevations_deg=(20.0,), input_size=64, split="all", seed0=7)
    table = run_bench("oracle_bbox_cylinders", [2], 1, tmp_path, s, pictures_per_count=1, progress=False)
    rows = read_rows(tmp_path / "scenes.csv")
    assert sorted(r["split"] for r in rows) == ["easy", "hard"] and {r["seed"] for r in rows} == {"7"}
    assert "oracle_bbox_cylinders [hard]" in table and "oracle_bbox_cylinders [easy]" in table
    assert (tmp_path / "pictures" / "oracle_bbox_cylinders_hard_2obj_seed7.png").is_file()
    assert "pictures/oracle_bbox_cylinders_hard_2obj_seed7.png" in (tmp_path / "summary.md").read_text()
    with pytest.raises(ValueError, match="another run"):  # the same folder with other seeds is refused
        run_bench(
            "oracle_bbox_cylinders", [2], 1, tmp_path, BenchSettings(**{**s.__dict__, "seed0": 0}), progress=False
        )
    with pytest.raises(ValueError, match="unknown split"):
        run_bench("oracle", [2], 1, tmp_path / "x", BenchSettings(split="medium"), progress=False)


def test_recon_bench_locks_its_folder_records_the_commit_and_drops_a_torn_line(tmp_path):
    """A second run into a folder a run is writing stops with one line before it writes anything; a killed
    run's half-written last row is cut and its scene runs again; config.json records versions and commit."""
    import json
    import subprocess

    from agents.evaluation.recon_bench import BenchSettings, read_rows, run_bench
    from agents.evaluation.run_folder import RunFolderBusy, RunLock

    s = BenchSettings(image_size=32, azimuths=4, elevations_deg=(20.0,), input_size=64, seed0=3)
    run_bench("oracle_bbox_cylinders", [2], 2, tmp_path, s, pictures_per_count=0, progress=False)
    csv_path = tmp_path / "scenes.csv"
    before = csv_path.read_text()
    assert len(read_rows(csv_path)) == 2
    with RunLock(tmp_path), pytest.raises(RunFolderBusy, match="in use by another run"):
        run_bench("oracle_bbox_cylinders", [2], 2, tmp_path, s, overwrite=True, progress=False)
    assert csv_path.read_text() == before  # --overwrite of a busy folder deleted nothing
    lines = before.splitlines(keepends=True)
    csv_path.write_text("".join(lines[:-1]) + lines[-1][: len(lines[-1]) // 2])  # killed mid-row
    run_bench("oracle_bbox_cylinders", [2], 2, tmp_path, s, pictures_per_count=0, progress=False)
    rows = read_rows(csv_path)
    assert sorted(r["seed"] for r in rows) == ["3", "4"] and all(r["f_0.01"] for r in rows)
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["versions"]["torch"] and config["versions"]["commit"]
    head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0 and config["versions"]["commit"] != "unknown":  # run from a git checkout
        assert config["versions"]["commit"].split("-")[0] == head.stdout.strip()
