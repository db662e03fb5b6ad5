"""Videos of the motion (issue 18): the env's opt-in sub-step frames, and `dreamgrasp rollout --video` writing a
playable MP4 with more frames than steps."""

from __future__ import annotations

import json
from pathlib import Path

import gymnasium as gym
import pytest

import dreamgrasp_env  # noqa: F401
from agents.cli import main

imageio = pytest.importorskip("imageio", reason="the video extra (moviepy, imageio-ffmpeg) is not installed")
pytest.importorskip("moviepy", reason="the video extra (moviepy) is not installed")


def test_render_substeps_is_checked_and_off_by_default() -> None:
    for bad, message in (
        ({"render_substeps": -1, "render_mode": "rgb_array"}, "render_substeps must be an int"),
        ({"render_substeps": 8}, "needs render_mode='rgb_array'"),
    ):
        with pytest.raises(ValueError, match=message):
            gym.make("DreamGrasp/ShelfDeclutter-v1", **bad)
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", image_size=32, render_mode="rgb_array")
    assert env.unwrapped.render_substeps == 0 and env.metadata["render_fps"] == 4
    env.close()


def test_rollout_video_is_a_playable_mp4_with_more_frames_than_steps(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ro"
    code = main(
        [
            "rollout",
            "-q",
            "--env",
            "DreamGrasp/ShelfDeclutter-v1",
            "--objects",
            "1",
            "--seed",
            "0",
            "--video",
            "--video-substeps",
            "96",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    steps = json.loads((out / "episode.json").read_text())["row"]["steps"]
    video = out / "rollout-episode-0.mp4"
    reader = imageio.get_reader(video)  # decoded back by ffmpeg: the file plays
    frames = sum(1 for _ in reader)
    meta = reader.get_meta_data()
    reader.close()
    print(f"rollout video: {frames} frames for {steps} steps, {meta['fps']} fps, {meta['size']}")
    assert steps >= 1 and frames > 5 * steps  # the arm moving, not one frame per pick-and-place
    assert meta["size"] == (320, 240) and meta["fps"] == 2.0  # 240 Hz physics / 96 (2.5, rounded): real time
