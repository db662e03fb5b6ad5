"""Runs stop when asked: SIGINT (a terminal's Ctrl-C, to the whole process group) or SIGTERM (Slurm, Kubernetes,
`timeout`) ends an eval, a recon-bench or a reconstruct within seconds, leaves no process of its group behind,
keeps every row and file whole, releases the run folder's lock, says how far it got in one line, exits 130 or
143, and the same command then resumes. Each run is a subprocess in its own session, waited on with a time-out,
so a run that does not stop fails its test instead of hanging the suite."""

from __future__ import annotations

import hashlib
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from agents.evaluation.results import read_rows
from agents.evaluation.run_folder import RunLock
from dreamgrasp_env import ENV_IDS

pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="process groups are read from /proc")

DECLUTTER = ENV_IDS[0]
GONE_S = 5.0  # a stopped run's whole process group is gone this long after the signal
TINY = [
    "--set",
    "coarse.iterations=4",
    "--set",
    "refine.iterations=0",
    "--set",
    "resolution=64",
    "--set",
    "model.num_gaussians=1500",
    "--set",
    "export.views=6",
    "--set",
    "export.resolution=32",
]
ENV = os.environ | {"OMP_NUM_THREADS": "1"}


class Run:
    """`python -m agents.cli ARGS` in a new session (its PID is the process group's id), output in files."""

    def __init__(self, folder: Path, name: str, *args: str) -> None:
        self.err_path, out_path = folder / f"{name}.stderr", folder / f"{name}.stdout"
        with self.err_path.open("w") as err, out_path.open("w") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "agents.cli", *args], stdout=out, stderr=err, env=ENV, start_new_session=True
            )
        self.pgid = self.proc.pid

    @property
    def stderr(self) -> str:
        return self.err_path.read_text()

    def stop(self, sig: int) -> float:
        """Send `sig` to the group, as a terminal's Ctrl-C does; wait (bounded) for the command; return the
        seconds until no process of the group was left."""
        t = time.monotonic()
        os.killpg(self.pgid, sig)
        self.proc.wait(timeout=30)  # a command that does not stop fails here, not by hanging the suite
        _wait_for(lambda: not live(self.pgid), 30, f"processes of the group still alive: {live(self.pgid)}")
        return time.monotonic() - t

    def kill_group(self) -> None:
        for pid in live(self.pgid):
            os.kill(pid, signal.SIGKILL)
        if self.proc.poll() is None:
            self.proc.wait(timeout=30)


def live(pgid: int) -> list[int]:
    """The processes of a process group that are alive (zombies left out: they have ended)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        state, _ppid, group = stat[stat.rfind(")") + 2 :].split()[:3]
        if int(group) == pgid and state != "Z":
            pids.append(int(entry.name))
    return pids


def _wait_for(ready: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not ready():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout:.0f} s: {what}")
        time.sleep(0.1)


@pytest.fixture
def runs(tmp_path) -> Iterator[Callable[..., Run]]:
    """Start runs; whatever is left of them when the test ends (a failure) is killed."""
    started: list[Run] = []

    def start(name: str, *args: str) -> Run:
        started.append(Run(tmp_path, name, *args))
        return started[-1]

    yield start
    for run in started:
        run.kill_group()


def _data_lines(path: Path) -> int:
    return max(0, len(path.read_text().splitlines()) - 1) if path.exists() else 0


def _check_stopped(run: Run, sig: int, seconds: float, out: Path, rows: int, total: int, unit: str) -> None:
    """Exit code, time to an empty group, the one line, no traceback, and a free run folder."""
    assert run.proc.returncode == 128 + sig, run.stderr[-3000:]
    assert seconds < GONE_S, f"the group took {seconds:.1f} s to end"
    name = signal.Signals(sig).name
    last = run.stderr.strip().splitlines()[-1]
    assert re.fullmatch(
        rf"interrupted \({name}\): {rows} of {total} {unit} done; run the same command to resume", last
    ), last
    assert "Traceback" not in run.stderr and "resubmitting" not in run.stderr, run.stderr[-3000:]
    with RunLock(out):  # released
        pass


EVAL = ["eval", "--env", DECLUTTER, "--agent", "oracle", "--objects", "1", "--episodes", "3", "--image-size", "32"]


def test_a_stopped_process_eval_ends_its_workers_keeps_its_rows_and_resumes(tmp_path, runs) -> None:
    """Stopped (SIGINT) once its first row is on disk: workers ended and joined (none resubmitted), the rows whole,
    no `pybullet build time` line from the workers; the same command then runs each remaining episode once. SIGTERM
    takes the same path (agents.interrupt.handling); the serial test below sends it."""
    sig = signal.SIGINT
    out = tmp_path / "run"
    cmd = [*EVAL, "--backend", "process", "--workers", "2", "--out", str(out)]
    run = runs("first", *cmd)
    _wait_for(lambda: _data_lines(out / "episodes.csv") >= 1 or run.proc.poll() is not None, 240, "a first row")
    assert run.proc.poll() is None, f"the eval ended before it was stopped: {run.stderr[-2000:]}"
    seconds = run.stop(sig)
    rows = read_rows(out / "episodes.csv")
    assert len(rows) == _data_lines(out / "episodes.csv") and (out / "episodes.csv").read_text().endswith("\n")
    _check_stopped(run, sig, seconds, out, len(rows), 3, "episodes")
    assert "pybullet build time" not in run.stderr

    again = runs("resume", *cmd, "-q")
    again.proc.wait(timeout=300)
    assert again.proc.returncode == 0, again.stderr[-3000:]
    assert sorted(int(r["seed"]) for r in read_rows(out / "episodes.csv")) == [0, 1, 2]
    assert "pybullet build time" not in again.stderr


def test_a_stopped_serial_eval_keeps_its_rows_and_resumes(tmp_path, runs) -> None:
    out = tmp_path / "run"
    cmd = [*EVAL, "--backend", "serial", "--out", str(out)]
    run = runs("first", *cmd)
    _wait_for(lambda: _data_lines(out / "episodes.csv") >= 1 or run.proc.poll() is not None, 240, "a first row")
    assert run.proc.poll() is None, f"the eval ended before it was stopped: {run.stderr[-2000:]}"
    seconds = run.stop(signal.SIGTERM)  # the process test above sends SIGINT
    rows = read_rows(out / "episodes.csv")
    assert len(rows) == _data_lines(out / "episodes.csv") >= 1
    _check_stopped(run, signal.SIGTERM, seconds, out, len(rows), 3, "episodes")

    again = runs("resume", *cmd, "-q")
    again.proc.wait(timeout=300)
    assert again.proc.returncode == 0, again.stderr[-3000:]
    assert sorted(int(r["seed"]) for r in read_rows(out / "episodes.csv")) == [0, 1, 2]


def test_a_second_signal_during_the_shutdown_ends_the_run_at_once(tmp_path, runs) -> None:
    """Ctrl-C twice: the second one, while the first one's shutdown runs, ends the command at once (its workers
    killed), without a traceback."""
    out = tmp_path / "run"
    run = runs("first", *EVAL, "--backend", "process", "--workers", "2", "--out", str(out))

    def workers_started() -> bool:
        kids = [p for p in live(run.pgid) if "spawn_main" in Path(f"/proc/{p}/cmdline").read_text(errors="replace")]
        return len(kids) >= 2 or run.proc.poll() is not None

    _wait_for(workers_started, 120, "two workers")
    time.sleep(1.0)
    assert run.proc.poll() is None, run.stderr[-2000:]
    os.killpg(run.pgid, signal.SIGINT)
    time.sleep(0.05)
    os.killpg(run.pgid, signal.SIGINT)
    run.proc.wait(timeout=30)
    _wait_for(lambda: not live(run.pgid), GONE_S, f"processes of the group still alive: {live(run.pgid)}")
    assert run.proc.returncode == 130, run.stderr[-3000:]
    assert "interrupted again (SIGINT): stopped at once" in run.stderr and "Traceback" not in run.stderr
    with RunLock(out):
        pass


def test_a_stopped_recon_bench_keeps_whole_scenes_and_resumes(tmp_path, runs) -> None:
    out = tmp_path / "bench"
    cmd = [
        "recon-bench",
        "--preset",
        "oracle",
        "--objects",
        "1",
        "--scenes",
        "20",
        "--image-size",
        "32",
        "--pictures",
        "0",
        "--out",
        str(out),
    ]
    run = runs("first", *cmd)
    _wait_for(lambda: _data_lines(out / "scenes.csv") >= 2 or run.proc.poll() is not None, 120, "two scenes")
    assert run.proc.poll() is None, f"the benchmark ended before it was stopped: {run.stderr[-2000:]}"
    seconds = run.stop(signal.SIGINT)
    text = (out / "scenes.csv").read_text()
    assert text.endswith("\n")
    done = _data_lines(out / "scenes.csv")  # the oracle row has one source: a row per scene
    _check_stopped(run, signal.SIGINT, seconds, out, done, 20, "scenes")

    again = runs("resume", *cmd, "-q")
    again.proc.wait(timeout=300)
    assert again.proc.returncode == 0, again.stderr[-3000:]
    import csv

    with (out / "scenes.csv").open() as f:
        seeds = sorted(int(r["seed"]) for r in csv.DictReader(f))
    assert seeds == list(range(20))


def _digests(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_a_stopped_reconstruct_replaces_nothing(tmp_path, runs) -> None:
    """A reconstruction stopped while it fits (with --overwrite over an earlier one) leaves the earlier files
    as they were."""
    views, out = tmp_path / "views", tmp_path / "recon"
    cap = runs("capture", "capture", "--objects", "1", "--image-size", "64", "--out", str(views))
    cap.proc.wait(timeout=120)
    assert cap.proc.returncode == 0, cap.stderr[-2000:]
    first = runs("first", "reconstruct", "--input", str(views), "--preset", "cgc_fast", *TINY, "--out", str(out))
    first.proc.wait(timeout=300)
    assert first.proc.returncode == 0, first.stderr[-2000:]
    before = _digests(out)

    long = [*TINY, "--set", "coarse.iterations=100000", "--set", "coarse.plateau_window=0"]
    run = runs(
        "long", "reconstruct", "--input", str(views), "--preset", "cgc_fast", *long, "--overwrite", "--out", str(out)
    )
    _wait_for(lambda: "coarse:" in run.stderr or run.proc.poll() is not None, 120, "the coarse stage")
    time.sleep(1.0)
    assert run.proc.poll() is None, run.stderr[-2000:]
    seconds = run.stop(signal.SIGINT)
    assert run.proc.returncode == 130, run.stderr[-3000:]
    assert seconds < GONE_S, f"the group took {seconds:.1f} s to end"
    last = run.stderr.strip().splitlines()[-1]
    assert last.endswith(f"interrupted (SIGINT): nothing in {out} was replaced; run the same command to start again")
    assert "Traceback" not in run.stderr
    assert _digests(out) == before


def test_a_signal_inside_a_deferred_block_is_raised_when_it_ends() -> None:
    """The module's contract, in a fresh interpreter: a signal inside deferred() lets the block finish, then
    comes as Interrupted with the signal's exit code; outside one it comes at once."""
    code = (
        "import os, signal, time\n"
        "from agents import interrupt\n"
        "with interrupt.handling():\n"
        "    try:\n"
        "        with interrupt.deferred():\n"
        "            os.kill(os.getpid(), signal.SIGTERM)\n"
        "            time.sleep(0.2)\n"
        "            print('block finished', flush=True)\n"
        "    except interrupt.Interrupted as stop:\n"
        "        print('raised', stop.exit_code, interrupt.requested() == signal.SIGTERM, flush=True)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=ENV)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split("\n")[:2] == ["block finished", "raised 143 True"]


def test_a_stop_that_c_code_swallowed_is_raised_again_without_a_traceback() -> None:
    """A signal whose Interrupted is raised where Python cannot pass it on (here a finalizer; python-fcl's collision
    callbacks are another) is not lost: it comes again a moment later, and nothing is printed for the first."""
    code = (
        "import gc, os, signal, time\n"
        "from agents import interrupt\n"
        "class Swallows:\n"
        "    def __del__(self):\n"
        "        os.kill(os.getpid(), signal.SIGINT)\n"
        "        time.sleep(0.01)\n"
        "with interrupt.handling():\n"
        "    try:\n"
        "        Swallows()\n"
        "        print('went on', flush=True)\n"
        "        t = time.monotonic()\n"
        "        while time.monotonic() - t < 5:\n"
        "            time.sleep(0.01)\n"
        "        print('not stopped', flush=True)\n"
        "    except interrupt.Interrupted as stop:\n"
        "        print('raised', stop.exit_code, f'{time.monotonic() - t:.1f}', flush=True)\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=ENV)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.split("\n")
    assert lines[0] == "went on" and lines[1].startswith("raised 130 ") and float(lines[1].split()[-1]) < 1.0, r.stdout
    assert not r.stderr, r.stderr
