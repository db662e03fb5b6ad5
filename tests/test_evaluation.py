"""Evaluation runs that survive what users and machines do to them: torn rows, two runs in one folder,
dead workers, bad input, rates of exactly 0 or 1."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.evaluation import ROW_FIELDS, EpisodeSpec, summarize, wilson
from agents.evaluation.evaluate import EvalSettings, plot_success, run_eval
from agents.evaluation.results import read_rows, repair
from agents.evaluation.run_folder import RunFolderBusy, RunLock
from dreamgrasp_env import ENV_IDS

DECLUTTER = ENV_IDS[0]


def _row(seed: int, success: bool = True, objects: int = 2) -> dict:
    return {
        "env": DECLUTTER,
        "agent": "oracle",
        "objects": objects,
        "seed": seed,
        "success": success,
        "steps": 2,
        "collisions": 0,
        "reason": "" if success else "no plan: x",
        "planning_s": 1.0,
        "mean_plan_s": 0.5,
        "execution_s": 1.0,
        "sim_s": 3.0,
        "decisions": 2,
        "failure": "" if success else "no plan",
    }


def _write(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ROW_FIELDS)
        w.writeheader()
        w.writerows(rows)


@pytest.mark.parametrize("cut", [-3, -40, -60])  # inside the last field, inside a number, inside the seed
def test_a_torn_last_row_is_dropped_and_its_episode_runs_again(tmp_path, cut) -> None:
    path = tmp_path / "episodes.csv"
    _write(path, [_row(0), _row(1)])
    path.write_text(path.read_text()[:cut])
    rows = repair(path)
    assert [int(r["seed"]) for r in rows] == [0]
    assert path.read_text().endswith("\n") and [int(r["seed"]) for r in read_rows(path)] == [0]


def test_rows_written_with_older_columns_are_upgraded(tmp_path) -> None:
    path = tmp_path / "episodes.csv"
    old = [k for k in ROW_FIELDS if k != "failure"]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old, extrasaction="ignore")
        w.writeheader()
        w.writerows([_row(0), _row(1, success=False)])
    rows = repair(path)
    assert next(csv.reader(path.open())) == ROW_FIELDS
    assert [r["failure"] for r in rows] == ["", "no plan"]


def test_summary_counts_each_episode_once() -> None:
    (s,) = summarize([_row(0, False), _row(0, True), _row(1, True)])
    assert s["episodes"] == 2 and s["successes"] == 2


@pytest.mark.parametrize("n", [6, 11, 21, 22, 31])
def test_rates_of_zero_and_one_give_valid_intervals_and_a_plot(tmp_path, n) -> None:
    for k in (0, n):
        lo, hi = wilson(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
    summary = summarize([_row(s, True) for s in range(n)] + [_row(s, False, objects=4) for s in range(n)])
    plot_success(summary, tmp_path / "rate.png", "t")
    assert (tmp_path / "rate.png").stat().st_size > 0


def test_wilson_matches_the_textbook() -> None:
    lo, hi = wilson(18, 20)
    assert abs(lo - 0.699) < 1e-3 and abs(hi - 0.972) < 1e-3


def test_a_second_run_into_a_locked_folder_is_refused_with_the_owner(tmp_path) -> None:
    with RunLock(tmp_path):
        code = (
            "from pathlib import Path; from agents.evaluation.run_folder import RunLock\n"
            f"with RunLock(Path({str(tmp_path)!r})): pass\n"
        )
        other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert other.returncode != 0 and f"PID {os.getpid()}" in other.stderr
        with pytest.raises(RunFolderBusy):  # another descriptor in this process is refused as well
            RunLock(tmp_path).__enter__()
    with RunLock(tmp_path):  # released: the next run gets it
        pass


def _cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "agents.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=os.environ | {"OMP_NUM_THREADS": "1"},
    )


@pytest.mark.parametrize(
    "args, message",
    [
        (["--objects", "9"], "--objects: 9 is not within 1..8"),
        (["--split", "bogus"], "--split: 'bogus' is not one of"),
        (["--workers", "0"], "--workers: need at least one worker"),
        (["--episodes", "0"], "--episodes: need at least one episode"),
        (["--agent", "psychic"], "--agent: unknown agent"),
        (["--env", "DreamGrasp/Juggle-v0"], "--env: unknown env"),
    ],
)
def test_bad_eval_input_is_one_line_before_anything_is_written(tmp_path, args, message) -> None:
    out = tmp_path / "run"
    full = ["eval", "--env", DECLUTTER, "--out", str(out), *args]
    if "--env" in args:
        full = ["eval", "--out", str(out), *args]
    r = _cli(*full)
    assert r.returncode == 2, r.stderr
    assert message in r.stderr and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("dreamgrasp eval: error:")
    assert not out.exists()


def test_a_rerun_into_another_runs_folder_says_which_setting_differs(tmp_path) -> None:
    (tmp_path / "config.json").write_text(
        json.dumps({"env": ENV_IDS[1], "agent": "oracle", "object_split": "test", "image_size": 64})
    )
    with pytest.raises(ValueError, match="env 'DreamGrasp/TargetRetrieval-v1' here"):
        run_eval(EvalSettings(DECLUTTER, "oracle", tmp_path, objects=[2], episodes=1, progress=False))


def test_obs_mode_reaches_the_env_and_is_part_of_a_run_folders_identity(tmp_path) -> None:
    """--obs-mode rgb makes the episodes' envs without the simulator's masks; a folder written before the key
    existed counts as rgb+masks, so a rgb run into it is refused naming obs_mode, and a bad mode is one line."""
    from agents.evaluation.episode import EpisodeSpec, run_episode

    with pytest.raises(ValueError, match="--obs-mode: 'depth' is not one of rgb\\+masks, rgb"):
        EvalSettings(DECLUTTER, "oracle", tmp_path, objects=[2], episodes=1, obs_mode="depth").check()
    (tmp_path / "config.json").write_text(
        json.dumps({"env": DECLUTTER, "agent": "oracle", "object_split": "test", "image_size": 64, "protocol": None})
    )
    with pytest.raises(ValueError, match="obs_mode 'rgb\\+masks' here, 'rgb' now"):
        run_eval(EvalSettings(DECLUTTER, "oracle", tmp_path, objects=[2], episodes=1, obs_mode="rgb", progress=False))
    agent = tmp_path / "looks.py"  # a user's agent that records which observation keys it was given
    agent.write_text(
        "import json, pathlib\n"
        "from agents import NoPlan\n"
        "class Looks:\n"
        "    def reset(self, obs, info):\n"
        f"        pathlib.Path({str(tmp_path / 'keys.json')!r}).write_text(json.dumps(sorted(obs)))\n"
        "    def act(self, obs, info):\n"
        "        raise NoPlan('only looking')\n"
        "def make_agent(env, seed):\n"
        "    return Looks()\n"
    )
    for mode, has_masks in (("rgb", False), ("rgb+masks", True)):
        run_episode(EpisodeSpec(DECLUTTER, f"{agent}:make_agent", 1, 0, obs_mode=mode), None, image_size=32)
        keys = json.loads((tmp_path / "keys.json").read_text())
        assert "rgb" in keys and ("masks" in keys) == has_masks


def test_cli_version_and_rollout_with_a_bad_agent() -> None:
    r = _cli("--version")
    assert r.returncode == 0 and r.stdout.startswith("dreamgrasp ")
    r = _cli("rollout", "--env", DECLUTTER, "--agent", "foo", "--out", "/tmp/never")
    assert r.returncode == 2 and "unknown agent 'foo'" in r.stderr and not Path("/tmp/never").exists()


def _children(pid: int) -> list[int]:
    out = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout
    return [int(p) for p in out.split()]


def test_a_killed_worker_loses_no_episode(tmp_path) -> None:
    """One worker of a process-backend eval is killed mid-episode; the run still ends with every seed."""
    out = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "agents.cli",
        "eval",
        "--env",
        DECLUTTER,
        "--agent",
        "oracle",
        "--objects",
        "1",
        "--episodes",
        "3",
        "--image-size",
        "32",
        "--backend",
        "process",
        "--workers",
        "2",
        "--out",
        str(out),
        "-q",
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=os.environ | {"OMP_NUM_THREADS": "1"}
    )
    victim = None
    deadline = time.time() + 120
    while victim is None and time.time() < deadline and proc.poll() is None:
        time.sleep(1.0)
        # spawn's workers are children of the eval (beside the resource tracker): kill the newest one
        kids = [k for k in _children(proc.pid) if "spawn_main" in Path(f"/proc/{k}/cmdline").read_text()]
        if len(kids) >= 2:
            time.sleep(4.0)  # well inside the first episodes
            victim = max(kids)
            os.kill(victim, signal.SIGKILL)
    stdout, stderr = proc.communicate(timeout=600)
    assert victim is not None, "no worker to kill"
    assert proc.returncode == 0, stderr[-2000:]
    rows = read_rows(out / "episodes.csv")
    assert sorted(int(r["seed"]) for r in rows) == [0, 1, 2]
    assert json.loads((out / "summary.json").read_text())["rows"][0]["episodes"] == 3


def test_two_runs_into_one_folder_do_not_double_count(tmp_path) -> None:
    out = tmp_path / "run"
    cmd = [
        "eval",
        "--env",
        DECLUTTER,
        "--agent",
        "oracle",
        "--objects",
        "1",
        "--episodes",
        "2",
        "--image-size",
        "32",
        "--out",
        str(out),
        "-q",
    ]
    first = subprocess.Popen(
        [sys.executable, "-m", "agents.cli", *cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    while not (out / ".lock").exists() and first.poll() is None:
        time.sleep(0.2)
    time.sleep(1.0)
    second = _cli(*cmd)
    first.communicate(timeout=600)
    assert first.returncode == 0
    assert second.returncode == 1 and "in use by another run (PID" in second.stderr
    rows = read_rows(out / "episodes.csv")
    assert sorted(int(r["seed"]) for r in rows) == [0, 1]


def test_episode_spec_rows_name_the_failure_kind() -> None:
    from agents.evaluation.episode import Failure, failed_row

    row = failed_row(EpisodeSpec(DECLUTTER, "oracle", 2, 5), Failure.ERROR, "error: the worker died 3 times")
    assert set(row) == set(ROW_FIELDS) and row["failure"] == "error" and row["success"] is False
    # a caller with words only (the backends) gets the columns an old row with them migrates to ...
    row = failed_row(EpisodeSpec(DECLUTTER, "oracle", 2, 5), Failure.ERROR, "error: RayTaskError: boom")
    assert row["error_type"] == "RayTaskError"
    # ... and one with the type gives it
    row = failed_row(EpisodeSpec(DECLUTTER, "oracle", 2, 5), Failure.ERROR, "error: the worker died", "WorkerDied")
    assert row["error_type"] == "WorkerDied"


def test_outcome_columns_are_json_cells_that_survive_the_csv(tmp_path) -> None:
    """A row is one CSV line: the JSON cells (commas, quotes, brackets) are quoted by the csv module and read
    back as they were; a row torn inside a JSON cell is dropped."""
    from agents.evaluation.results import EPISODES, decision_seconds, json_list

    pairs = [["robot/panda_leftfinger", 'a "quoted", label', "approach"], ["mug", "shelf/board", "close"]]
    row = _row(0, success=False) | {
        "failure": "collision",
        "decision_s": json.dumps([3.4, 0.2]),
        "pairs": json.dumps(pairs),
        "lost": "[]",
        "phase": "close",
    }
    path = tmp_path / "episodes.csv"
    EPISODES.append(path, [row])
    EPISODES.append(path, [_row(1)])
    back = read_rows(path)
    assert path.read_text().count("\n") == 3  # the header and one line per row
    assert json_list(back[0]["pairs"]) == pairs and decision_seconds(back[0]) == [3.4, 0.2]
    assert back[0]["phase"] == "close" and json_list(back[1]["pairs"]) == []
    text = path.read_text()
    path.write_text(text[: text.index('"[[') + 12])  # cut inside the pairs cell of the first row
    assert repair(path) == []


def test_old_rows_are_migrated_on_read(tmp_path) -> None:
    """An episodes CSV of the previous release (no outcome columns, `decision_s` space-joined) reads with
    today's columns, and repair rewrites it with today's header."""
    path = tmp_path / "episodes.csv"
    old_fields = ROW_FIELDS[: ROW_FIELDS.index("decision_s") + 1]
    collided = {
        "failure": "collision",
        "decision_s": "0.500",
        "reason": "collision: contact object 2 (mug) - side_table during carry",
    }
    rows = [_row(0) | {"decision_s": "0.500 0.500"}, _row(1, success=False) | collided]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old_fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    ok, collided = read_rows(path)
    assert json.loads(ok["decision_s"]) == [0.5, 0.5] and ok["pairs"] == "[]" and ok["stage"] == ""
    assert json.loads(collided["pairs"]) == [["mug", "side_table", "carry"]] and collided["phase"] == "carry"
    assert [r["reason"] for r in repair(path)] == ["", rows[1]["reason"]]  # the words stay as they were
    assert next(csv.reader(path.open())) == ROW_FIELDS and read_rows(path) == [ok, collided]


def test_process_backend_recycles_workers_without_hanging(monkeypatch) -> None:
    """Workers are retired every TASKS_PER_WORKER episodes. With ProcessPoolExecutor's own
    max_tasks_per_child that hangs on Python 3.11-3.13 once the workers retire with work still queued
    (CPython gh-115634: a declutter-2 protocol run stopped after 2 workers x 8 episodes); one pool per
    batch does not. One worker retiring after every 2 episodes, five episodes (the CPython reproducer's
    case, 1 < max_tasks_per_child < episodes / workers): all rows arrive in time."""
    import threading

    from agents.evaluation import backends

    monkeypatch.setattr(backends, "TASKS_PER_WORKER", 2)
    specs = [EpisodeSpec(DECLUTTER, "oracle", 1, s) for s in range(5)]
    rows: list[dict] = []
    worker = threading.Thread(target=backends.run_specs, args=(specs, "process", 1, 32, rows.append), daemon=True)
    worker.start()
    worker.join(timeout=300)
    assert not worker.is_alive(), f"the process backend hung after {len(rows)} of 5 episodes"
    assert sorted(r["seed"] for r in rows) == [0, 1, 2, 3, 4]
