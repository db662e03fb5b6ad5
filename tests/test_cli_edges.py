"""The CLI's rough edges a new user met (the report issue): each one line or a right default now."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from agents.cli import build_parser, main
from agents.evaluation.rows import counted

REPO = Path(__file__).resolve().parents[1]


def _sub(name: str) -> argparse.ArgumentParser:
    action = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices[name]


def test_rollout_with_too_few_objects_for_retrieval_is_one_line(capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["rollout", "--env", "DreamGrasp/TargetRetrieval-v1", "--objects", "2", "--out", "unused"])
    assert stop.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("--objects: DreamGrasp/TargetRetrieval-v1 holds 3 to 8 objects per scene, got 2")
    assert not any("Traceback" in line for line in err)


def test_rollout_defaults_its_env_as_eval_and_capture_do() -> None:
    args = build_parser().parse_args(["rollout", "--out", "x"])
    assert args.env == build_parser().parse_args(["capture", "--out", "x"]).env == "DreamGrasp/ShelfDeclutter-v1"


def test_required_and_unset_options_show_no_default() -> None:
    for name in ("rollout", "eval", "reconstruct", "capture", "recon-bench"):
        text = _sub(name).format_help()
        assert "(default: None)" not in text, name
    assert "(default: 256)" in _sub("capture").format_help()


def test_the_video_hint_names_an_install_that_works() -> None:
    from agents.cli.common import VIDEO_HINT

    assert "pip install -e '.[video]'" in VIDEO_HINT and "dreamgrasp[video]" not in VIDEO_HINT


def test_reconstruct_quiet_prints_no_progress_bars(tmp_path: Path) -> None:
    views = tmp_path / "views"
    assert main(["capture", "--objects", "2", "--image-size", "48", "--out", str(views)]) == 0
    out = tmp_path / "recon"
    cmd = [sys.executable, "-m", "agents.cli", "reconstruct", "-q", "--input", str(views)]
    cmd += ["--preset", str(REPO / "examples" / "tiny_cpu.yaml"), "--set", "coarse.iterations=2", "--out", str(out)]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=REPO)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "it/s" not in done.stderr and "%|" not in done.stderr, done.stderr[-2000:]


def test_the_serial_backend_records_one_worker(tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["eval", "--env", "DreamGrasp/ShelfDeclutter-v1", "--objects", "1", "--episodes", "1", "-q"]
    assert main([*argv, "--image-size", "32", "--out", str(out)]) == 0
    assert json.loads((out / "config.json").read_text())["workers"] == 1
    assert "1 objects" not in (out / "summary.md").read_text()


def test_counts_read_as_words() -> None:
    assert (counted(1, "object"), counted(4, "object"), counted("1", "scene")) == ("1 object", "4 objects", "1 scene")


def test_gym_make_defaults_to_the_split_the_cli_uses() -> None:
    import gymnasium as gym

    import dreamgrasp_env

    cli = build_parser().parse_args(["capture", "--out", "x"]).split
    for env_id in dreamgrasp_env.LATEST_ENV_IDS:
        env = gym.make(env_id, image_size=32)
        try:
            assert env.unwrapped.object_split == cli == "test", env_id
        finally:
            env.close()
