"""Failure replays on the eval page and the step pictures they use (the report issue): each step's grasp is drawn on
the observation the step was decided from; a failed episode's page section has its last step's animation (a GIF), its
decision views and its 3D scene (belief, truth, shelf, gripper, the collided body in red), which headless Chromium
draws (tests/test_report.py's SwiftShader setup)."""

from __future__ import annotations

import base64
import io
import json
import re
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from PIL import Image
from test_report import near, needs_chromium, screenshot, viewer_area

import dreamgrasp_env  # noqa: F401
from agents.cli import main
from agents.evaluation.episode import EpisodeSpec, run_episode
from agents.evaluation.pictures import TARGET_RING, project, save_step, target_pixel
from agents.evaluation.replays import COLLISION_COLOUR, GIF_WIDTH, GRIPPER_COLOUR, collided, env_action, exact_action

REPO = Path(__file__).resolve().parents[1]
FAILING_AGENT = "tests/replay_agent.py:make_agent"  # grasps 1 cm below the board: a collision at the first step
DECLUTTER = "DreamGrasp/ShelfDeclutter-v1"


def test_step_pictures_draw_each_grasp_on_the_observation_it_was_decided_from(tmp_path: Path) -> None:
    """Step 0's views: the drawn grasp marker (the red circle) is on the grasped object's mask in the observation
    at reset. Before, step 0's views had no grasp (step k's grasp was drawn on the observation after step k)."""
    out = tmp_path / "ep"
    row = run_episode(EpisodeSpec(DECLUTTER, "oracle", 2, 0), out, image_size=96)
    log = json.loads((out / "episode.json").read_text())
    grasped = log["steps"][0]["grasped"]
    assert grasped is not None, row["reason"]
    env = gym.make(DECLUTTER, num_objects=2, object_split="test", image_size=96)
    try:
        before, _ = env.reset(seed=0)  # the decision's observation (same seed, same scene)
    finally:
        env.close()
    drawn = np.asarray(Image.open(out / "step00_views.png").convert("RGB")).astype(int)
    raw = np.concatenate(list(before["rgb"]), axis=1).astype(int)
    assert drawn.shape == raw.shape
    marker = np.all(drawn == (255, 0, 0), axis=-1) & np.any(drawn != raw, axis=-1)
    assert marker.sum() > 5, "no grasp marker in step 0's views"
    grasp = np.asarray(log["decisions"][0]["grasp"])
    w = before["rgb"].shape[2]
    for v in range(2):
        ys, xs = np.nonzero(marker[:, v * w : (v + 1) * w])
        if not len(xs):
            continue
        u, y = project(before["intrinsic_cv"][v], np.linalg.inv(before["cam2world"][v]), grasp[:3])
        assert abs(xs.mean() - u) < 2 and abs(ys.mean() - y) < 2  # the marker is the grasp's projection
        around = before["masks"][v][int(round(y)) - 1 : int(round(y)) + 2, int(round(u)) - 1 : int(round(u)) + 2]
        assert (around == grasped).any(), f"view {v}: the marker is off the grasped object's mask"


def test_target_ring_at_the_mask_centre_or_the_envs_point(tmp_path: Path) -> None:
    masks = np.zeros((2, 40, 40), np.uint8)
    masks[0, 10:21, 20:31] = 3  # centre (u, v) = (25, 15)
    obs = {
        "rgb": np.zeros((2, 40, 40, 3), np.uint8),
        "masks": masks,
        "intrinsic_cv": np.stack([np.eye(3)] * 2),
        "cam2world": np.stack([np.eye(4)] * 2),
    }
    assert target_pixel(obs, 0, {"id": 3}) == (25.0, 15.0)
    assert target_pixel(obs, 1, {"id": 3}) is None  # hidden in view 1
    assert target_pixel(obs, 1, {"id": 3, "point": [1, 7, 8]}) == (7.0, 8.0)
    save_step(tmp_path, 0, obs, None, None, {"id": 3})
    img = np.asarray(Image.open(tmp_path / "step00_views.png").convert("RGB"))
    ys, xs = np.nonzero(np.all(img == TARGET_RING, axis=-1))
    assert len(xs) > 10 and abs(xs.mean() - 25) < 1.5 and abs(ys.mean() - 15) < 1.5 and xs.max() < 40


def test_collided_names_the_objects_and_shelf_parts() -> None:
    contacts = [
        {"a": {"kind": "robot", "label": "robot", "link": "hand"}, "b": {"kind": "shelf", "label": "shelf/board"}},
        {"a": {"kind": "robot", "label": "robot"}, "b": {"kind": "object", "id": 2, "label": "mug"}},
    ]
    assert collided(contacts) == ({2}, {"board"})


@pytest.fixture(scope="module")
def failing_run(tmp_path_factory) -> Path:
    """Two episodes that collide at their first step (seconds)."""
    out = tmp_path_factory.mktemp("replays") / "eval"
    args = ["eval", "-q", "--env", DECLUTTER, "--agent", FAILING_AGENT, "--objects", "2", "--episodes", "2"]
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(REPO)
        assert main([*args, "--image-size", "64", "--out", str(out)]) == 0
    return out


def gif_frames(data: bytes) -> tuple[int, tuple[int, int]]:
    img = Image.open(io.BytesIO(data))
    return img.n_frames, img.size


def test_each_failed_episode_keeps_a_replay_in_its_folder(failing_run: Path) -> None:
    for seed in (0, 1):
        folder = failing_run / "episodes" / f"2obj_seed{seed}"
        log = json.loads((folder / "episode.json").read_text())
        assert log["row"]["failure"] == "collision"
        assert log["replay"]["matches"] is True, log["replay"]  # the re-simulation ended as the episode did
        frames, size = gif_frames((folder / "failure.gif").read_bytes())
        assert frames > 1 and size[0] == GIF_WIDTH and (folder / "failure.gif").stat().st_size < 1_000_000
        assert (folder / "step00_views.png").is_file() and (folder / "decision_00.glb").is_file()


def test_eval_page_has_a_replay_per_failed_episode(failing_run: Path) -> None:
    page = (failing_run / "index.html").read_text()
    sections = page.split("<h3>")[1:]
    assert len(sections) == 2, "one replay per failed episode"
    for j, section in enumerate(sections):
        gifs = re.findall(r'src="data:image/gif;base64,([^"]+)"', section)
        assert len(gifs) == 1 and gif_frames(base64.b64decode(gifs[0]))[0] > 1
        assert 'alt="step00_views.png"' in section
        assert f'dgViewer("replay{j}"' in section
    assert 'href="episodes/2obj_seed0/"' in page and 'href="episodes/2obj_seed1/"' in page


def only_viewer(page: Path, j: int, name: str, js: str = "") -> Path:
    """A copy of the page showing replay j's 3D view alone (at the top), running `js` once its legend is built."""
    out = page.with_name(f"{name}.html")
    script = f"""<script>(function go() {{
      if (!document.querySelector('#replay{j}-legend input')) return setTimeout(go, 50);
      const keep = document.getElementById('replay{j}').parentElement;
      for (const el of Array.from(document.body.children)) if (el !== keep) el.style.display = 'none';
      {js}
    }})();</script></body>"""
    out.write_text(page.read_text().replace("</body>", script))
    return out


HIDE_GRIPPER = """for (const lab of document.querySelectorAll('#replay{j}-legend label.head'))
  if (lab.textContent.trim() === 'gripper') lab.querySelector('input').click();"""


@needs_chromium
@pytest.mark.parametrize("j", [0, 1])
def test_replay_scene_shows_the_collided_body_in_red_and_the_gripper(failing_run: Path, tmp_path: Path, j) -> None:
    page = failing_run / "index.html"
    box, _ = viewer_area(screenshot(only_viewer(page, j, f"r{j}"), tmp_path / "r.png", tmp_path))
    red, blue = int(near(box, COLLISION_COLOUR).sum()), int(near(box, GRIPPER_COLOUR).sum())
    assert red > 300 and blue > 50, {"red": red, "gripper": blue}
    hidden = only_viewer(page, j, f"h{j}", HIDE_GRIPPER.replace("{j}", str(j)))
    box, _ = viewer_area(screenshot(hidden, tmp_path / "h.png", tmp_path))
    assert near(box, GRIPPER_COLOUR).sum() < 10 and near(box, COLLISION_COLOUR).sum() > 300
    print(f"replay {j}: red {red} px, gripper {blue} px, gripper hidden: 0")


def test_a_retrieval_action_replays_from_its_logged_form() -> None:
    """episode.json keeps actions as lists (`exact_action`); the replay gives them back to the env. A retrieval
    action's mode went back as float32, the env refused it, and no retrieval failure had its animation."""
    env = gym.make("DreamGrasp/TargetRetrieval-v1", num_objects=3, image_size=32)
    env.reset(seed=0)
    far = np.array([0.9, 0.9, 0.9, 0.0, 0.0, 0.0, 1.0], dtype=np.float32)  # out of reach: refused before moving
    logged = json.loads(json.dumps(exact_action({"mode": 0, "grasp": far, "place": far})))
    *_, info = env.step(env_action(logged))
    env.close()
    assert info["reason"] is not None and "mode" not in str(info.get("detail", ""))
