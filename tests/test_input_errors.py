"""Bad input gets a one-line error that names it, before anything is built or written (issue 17).

The env's constructor arguments and a camera's geometry; a human render mode without an X server;
PyBullet's noise on stdout; and every way a views folder for `dreamgrasp reconstruct` can be broken.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image

import dreamgrasp_env
from dreamgrasp_env.envs import shelf_env
from dreamgrasp_env.sim.bullet import quiet_c_stdout, x_display_problem
from dreamgrasp_env.sim.camera import CameraConfig
from dreamgrasp_env.utils.transforms import look_at_cv
from recon.io import read_views_folder, write_views_folder
from recon.views import ReconInputError

ROOT = Path(__file__).resolve().parents[1]


def _one_line(error: BaseException) -> str:
    message = str(error)
    assert message and "\n" not in message, repr(message)
    return message


# ---------------------------------------------------------------------------------- gym.make arguments
BAD_ARGUMENTS = {
    "num_objects str": ({"num_objects": "3"}, "num_objects must be an int or a .min, max. pair of ints, got str"),
    "num_objects 1-tuple": ({"num_objects": (3,)}, r"num_objects .* got tuple \(3,\)"),
    "num_objects float": ({"num_objects": 2.0}, "num_objects .* got float 2.0"),
    "num_objects bool": ({"num_objects": True}, "num_objects .* got bool True"),
    "num_objects reversed": ({"num_objects": (5, 3)}, r"num_objects \(min, max\) needs min <= max, got \(5, 3\)"),
    "num_objects float pair": ({"num_objects": (3.0, 4)}, "num_objects .* pair of ints"),
    "num_objects too many": ({"num_objects": 9}, r"num_objects .* within \[\d, 8\]"),
    "cameras strings": ({"cameras": ["a", "b"]}, "cameras must be a list of two CameraConfig, got an element of type"),
    "cameras a string": ({"cameras": "ab"}, "cameras must be a list of two CameraConfig, got str 'ab'"),
    "cameras one camera": ({"cameras": shelf_env.default_cameras()[0]}, "cameras must be a list .* got CameraConfig"),
    "cameras three": ({"cameras": shelf_env.default_cameras() * 2}, "cameras: the observation has two views, got 4"),
    "cameras empty": ({"cameras": []}, "cameras: the observation has two views, got 0"),
    "library str": ({"library": "x"}, "library must be an ObjectLibrary or None, got str 'x'"),
    "image_size bool": ({"image_size": True}, "image_size must be an int in .16, 2048., got True"),
    "image_size float": ({"image_size": 64.0}, "image_size must be an int"),
    "max_steps bool": ({"max_steps": True}, "max_steps must be a positive int, got True"),
    "object_split": (
        {"object_split": "bogus"},
        "object_split must be one of train, test, easy, hard, all, got 'bogus'",
    ),  # noqa: E501
    "shelf": ({"shelf": {"inner_width": 1}}, "shelf must be a ShelfConfig or None, got dict"),
    "obs_mode": ({"obs_mode": ["rgb"]}, "obs_mode must be one of"),
    "render_mode": ({"render_mode": "window"}, "render_mode must be one of"),
}


@pytest.fixture
def nothing_built(monkeypatch):
    """Argument errors must come before the object library, the simulation or the IK copy is built."""

    def built(*args, **kwargs):
        raise AssertionError("built something before checking the arguments")

    for name in ("default_library", "BulletSim", "PandaKinematics", "Shelf"):
        monkeypatch.setattr(shelf_env, name, built)


@pytest.mark.filterwarnings("ignore:.*not in the possible render_modes:UserWarning")  # gym.make's, before ours
@pytest.mark.parametrize("env_id", dreamgrasp_env.LATEST_ENV_IDS)
@pytest.mark.parametrize("case", list(BAD_ARGUMENTS))
def test_bad_make_arguments_are_one_line_value_errors_naming_the_argument(env_id, case, nothing_built) -> None:
    kwargs, message = BAD_ARGUMENTS[case]
    with pytest.raises(ValueError, match=message) as error:
        gym.make(env_id, **kwargs)
    _one_line(error.value)


@pytest.mark.parametrize("env_cls", [shelf_env.ShelfDeclutterEnv, shelf_env.TargetRetrievalEnv])
def test_good_object_counts_still_pass_the_check(env_cls) -> None:
    env = object.__new__(env_cls)  # the check needs only the class's limits
    assert env._check_num_objects(np.int64(4)) == (4, 4)
    assert env._check_num_objects([3, 5]) == (3, 5)
    assert env._check_num_objects((np.int32(4), 4)) == (4, 4)


# ---------------------------------------------------------------------------------- cameras
BAD_CAMERAS = {
    "eye == target": ({"eye": (0.1, 0.2, 0.5), "target": (0.1, 0.2, 0.5)}, "eye and target are the same point"),
    "up along the view": ({"eye": (0.0, 0.0, 1.0), "target": (0.0, 0.0, 0.0)}, "up .* is parallel to the viewing"),
    "up against the view": ({"eye": (0, 0, 0), "target": (0, 0, 2), "up": (0, 0, -1)}, "up .* is parallel to the"),
    "up zero": ({"target": (1.0, 0.0, 0.0), "up": (0, 0, 0)}, "up is the zero vector"),
    "eye 2-vector": ({"eye": (1.0, 2.0), "target": (0, 0, 0)}, "eye must be a finite 3-vector"),
    "eye NaN": ({"eye": (np.nan, 0.0, 1.0), "target": (1.0, 0.0, 0.0)}, "eye must be a finite 3-vector"),
    "fov zero": ({"fov_deg": 0.0}, r"fov_deg must be in \(1, 179\), got 0.0"),
    "fov negative": ({"fov_deg": -30.0}, r"fov_deg must be in \(1, 179\)"),
    "fov NaN": ({"fov_deg": float("nan")}, "fov_deg must be a finite number"),
    "fov str": ({"fov_deg": "60"}, "fov_deg must be a finite number"),
    "width zero": ({"width": 0}, "width must be a positive int, got 0"),
    "height negative": ({"height": -4}, "height must be a positive int, got -4"),
    "width bool": ({"width": True}, "width must be a positive int, got True"),
    "width float": ({"width": 64.0}, "width must be a positive int"),
    "near > far": ({"near": 2.0, "far": 1.0}, "need 0 < near < far"),
    "K ragged": ({"K": ((100, 0, 32), (0, 100), (0, 0, 1))}, "K must be a finite 3x3"),
    "K zero focal": ({"K": ((0, 0, 32), (0, 100, 32), (0, 0, 1))}, "K needs positive focal lengths"),
    "cam2world not rigid": ({"cam2world_matrix": tuple(map(tuple, 2 * np.eye(4)))}, "cam2world_matrix is not rigid"),
}
GOOD_LOOK_AT = {"eye": (0.1, 0.0, 0.5), "target": (0.7, 0.0, 0.3)}


@pytest.mark.parametrize("case", list(BAD_CAMERAS))
def test_a_bad_camera_fails_at_construction_with_one_line(case) -> None:
    fields, message = BAD_CAMERAS[case]
    with pytest.raises(ValueError, match=f"CameraConfig 'cam': {message}") as error:
        CameraConfig("cam", **{**GOOD_LOOK_AT, **fields})
    _one_line(error.value)


def test_good_cameras_still_construct_and_give_finite_extrinsics() -> None:
    cams = [*shelf_env.default_cameras(64), shelf_env.third_person_camera()]
    cams.append(CameraConfig("given", cam2world_matrix=tuple(map(tuple, look_at_cv((0, 0, 1), (1, 0, 1))))))
    cams.append(cams[0].with_size(32, 24))
    for cam in cams:
        assert np.all(np.isfinite(cam.extrinsic_cv)) and np.all(np.isfinite(cam.intrinsic_cv))


# ---------------------------------------------------------------------------------- PyBullet and the process
def _python(code: str, **env: str) -> subprocess.CompletedProcess:
    environ = {**os.environ, **env}
    return subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, env=environ, capture_output=True, text=True, timeout=300
    )


def test_human_render_mode_without_an_x_server_is_a_python_exception() -> None:
    if x_display_problem(":99") is None:
        pytest.skip("an X server answers at :99 on this machine")
    code = (
        "import sys, gymnasium as gym, dreamgrasp_env\n"
        "from dreamgrasp_env.sim.bullet import GuiUnavailable\n"
        "try:\n"
        f"    gym.make({dreamgrasp_env.ENV_IDS[0]!r}, num_objects=2, render_mode='human')\n"
        "except GuiUnavailable as error:\n"
        "    print(f'caught: {error}')\n"
        "    sys.exit(3)\n"
        "print('no error')\n"
    )
    run = _python(code, DISPLAY=":99")
    assert run.returncode == 3, (run.returncode, run.stdout, run.stderr)
    line = run.stdout.strip()
    assert "\n" not in line and "no X server listens at DISPLAY=':99'" in line and "render_mode='rgb_array'" in line
    assert "cannot connect to X server" not in run.stderr


@pytest.mark.parametrize("env_id", dreamgrasp_env.LATEST_ENV_IDS)
def test_creating_and_stepping_an_env_prints_nothing_on_stdout(env_id) -> None:
    code = (
        "import gymnasium as gym, dreamgrasp_env\n"
        "print('before', end='')\n"  # unflushed Python output must survive the redirect, in order
        f"env = gym.make({env_id!r}, image_size=32)\n"
        "env.reset(seed=0)\n"
        "env.close()\n"
        f"env = gym.make({env_id!r}, image_size=32, render_mode='rgb_array')\n"
        "env.reset(seed=1)\n"
        "env.render()\n"
        "env.close()\n"
        "print('|MARKER')\n"
    )
    run = _python(code)
    assert run.returncode == 0, run.stderr
    assert run.stdout == "before|MARKER\n", run.stdout


def test_quiet_c_stdout_restores_descriptor_one(capfd) -> None:
    print("kept 1", flush=True)
    with quiet_c_stdout():
        os.write(1, b"dropped\n")
    print("kept 2", flush=True)
    assert capfd.readouterr().out == "kept 1\nkept 2\n"


# ---------------------------------------------------------------------------------- views folders
def _valid_folder(path: Path) -> Path:
    rng = np.random.default_rng(0)
    V, H, W = 2, 24, 32
    rgb = rng.integers(0, 256, (V, H, W, 3), dtype=np.uint8)
    masks = rng.integers(0, 3, (V, H, W))
    K = np.repeat(np.array([[[40.0, 0, W / 2], [0, 40.0, H / 2], [0, 0, 1]]]), V, axis=0)
    cam2world = np.stack([look_at_cv((0.1, y, 0.5), (0.7, 0.0, 0.3)) for y in (0.18, -0.18)])
    workspace = {"lower": [0.5, -0.3, 0.2], "upper": [0.9, 0.3, 0.5]}
    return write_views_folder(path, rgb, masks, K, cam2world, {1: "mug", 2: "can"}, workspace)


def _edit_cameras(folder: Path, edit) -> None:
    meta = json.loads((folder / "cameras.json").read_text())
    edit(meta)
    (folder / "cameras.json").write_text(json.dumps(meta))


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


BROKEN_FOLDERS = {
    "truncated rgb": (lambda f: _truncate(f / "view0_rgb.png"), "view0_rgb.png: not a readable image"),
    "truncated mask": (lambda f: _truncate(f / "view1_mask.png", 0.7), "view1_mask.png: not a readable image"),
    "png header": (lambda f: (f / "view1_rgb.png").write_bytes(b"not a png"), "view1_rgb.png: not a readable image"),
    "missing png": (lambda f: (f / "view1_rgb.png").unlink(), "view1_rgb.png: missing .named by view 'view1'"),
    "broken cameras.json": (lambda f: _truncate(f / "cameras.json"), "cameras.json: not valid JSON"),
    "broken labels.json": (lambda f: (f / "labels.json").write_text("{1: mug"), "labels.json: not valid JSON"),
    "labels not ids": (lambda f: (f / "labels.json").write_text('{"a": "mug"}'), "labels.json: entries map a mask id"),
    "cameras.json a list": (lambda f: (f / "cameras.json").write_text("[]"), "cameras.json: expected an object"),
    "3-channel mask": (
        lambda f: Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(f / "view0_mask.png"),
        r"view0_mask.png: a mask must be one channel .* got 3 channels \(mode RGB\)",
    ),
    "ragged K": (
        lambda f: _edit_cameras(f, lambda m: m["views"][1].update(K=[[40, 0, 16], [0, 40], [0, 0, 1]])),
        "cameras.json: view 'view1': K must be a 3x3 matrix of numbers, got a ragged",
    ),
    "K 2x3": (
        lambda f: _edit_cameras(f, lambda m: m["views"][0].update(K=[[40, 0, 16], [0, 40, 12]])),
        r"cameras.json: view 'view0': K must be 3x3, got shape \(2, 3\)",
    ),
    "K text": (
        lambda f: _edit_cameras(f, lambda m: m["views"][0].update(K="eye(3)")),
        "cameras.json: view 'view0': K must be a 3x3 matrix",
    ),
    "cam2world NaN": (
        lambda f: _edit_cameras(f, lambda m: m["views"][0]["cam2world"][0].__setitem__(3, float("nan"))),
        "cameras.json: view 'view0': cam2world contains NaN or inf",
    ),
    "missing K": (
        lambda f: _edit_cameras(f, lambda m: m["views"][0].pop("K")),
        r"cameras.json: views\[0\] is missing key\(s\) \['K'\]",
    ),
    "missing name": (
        lambda f: _edit_cameras(f, lambda m: m["views"][1].pop("name")),
        r"cameras.json: views\[1\] is missing key\(s\) \['name'\]",
    ),
    "name with a path": (
        lambda f: _edit_cameras(f, lambda m: m["views"][1].update(name="../view1")),
        r"cameras.json: views\[1\]: 'name' must be a file-name stem",
    ),
    "missing views": (lambda f: _edit_cameras(f, lambda m: m.pop("views")), "cameras.json: missing key 'views'"),
    "missing workspace": (
        lambda f: _edit_cameras(f, lambda m: m.pop("workspace")),
        "cameras.json: missing key 'workspace'",
    ),
    "workspace without upper": (
        lambda f: _edit_cameras(f, lambda m: m["workspace"].pop("upper")),
        "cameras.json: workspace: workspace needs 3-vectors",
    ),
    "mask of another size": (
        lambda f: Image.fromarray(np.zeros((12, 16), np.uint16)).save(f / "view1_mask.png"),
        "view1_mask.png is 16x12 pixels but view1_rgb.png is 32x24",
    ),
    "width disagrees": (
        lambda f: _edit_cameras(f, lambda m: m["views"][0].update(width=64)),
        "cameras.json: view 'view0': width 64 but view0_rgb.png is 32 pixels",
    ),
}


def test_a_valid_folder_reads_back_what_was_written(tmp_path) -> None:
    views, labels, workspace = read_views_folder(_valid_folder(tmp_path / "views"))
    assert views["rgb"].shape == (2, 24, 32, 3) and views["rgb"].dtype == np.uint8
    assert views["masks"].shape == (2, 24, 32) and views["masks"].max() == 2
    assert views["K"].shape == (2, 3, 3) and views["cam2world"].shape == (2, 4, 4)
    assert labels == {1: "mug", 2: "can"} and workspace["upper"] == [0.9, 0.3, 0.5]


@pytest.mark.parametrize("case", list(BROKEN_FOLDERS))
def test_a_broken_views_folder_is_one_line_naming_the_file(tmp_path, case) -> None:
    folder = _valid_folder(tmp_path / "views")
    breaking, message = BROKEN_FOLDERS[case]
    breaking(folder)
    with pytest.raises(ReconInputError, match=message) as error:
        read_views_folder(folder)
    assert str(folder) in _one_line(error.value)


@pytest.mark.parametrize(
    "case", ["truncated rgb", "broken cameras.json", "3-channel mask", "ragged K", "missing K", "mask of another size"]
)
def test_reconstruct_on_a_broken_folder_exits_2_and_writes_nothing(tmp_path, case, capsys) -> None:
    from agents.cli import main

    folder = _valid_folder(tmp_path / "views")
    breaking, message = BROKEN_FOLDERS[case]
    breaking(folder)
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exit_:
        main(["reconstruct", "--input", str(folder), "--out", str(out)])
    assert exit_.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("dreamgrasp reconstruct: error: --input: ") and str(folder) in last, last
    assert not out.exists()
