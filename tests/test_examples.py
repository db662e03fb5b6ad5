"""The examples/ scripts run (issue 18): the gym.make loop, a reconstruction of a captured views folder, and
`dreamgrasp eval` of the custom agent for 2 seeds; a bad --agent factory is one line."""

from __future__ import annotations

import csv
import runpy
import sys
from pathlib import Path

import pytest

from agents.cli import main

REPO = Path(__file__).resolve().parents[1]
EXAMPLES = REPO / "examples"


def _run_script(monkeypatch, capsys, script: str, *argv: str) -> str:
    """Run an example as `python examples/<script> ARGS` would (as __main__, in this process: no second start-up)."""
    monkeypatch.setattr(sys, "argv", [str(EXAMPLES / script), *argv])
    runpy.run_path(str(EXAMPLES / script), run_name="__main__")
    return capsys.readouterr().out


def test_gym_loop_example_runs_an_episode(monkeypatch, capsys) -> None:
    out = _run_script(monkeypatch, capsys, "gym_loop.py", "--objects", "1", "--seed", "0", "--image-size", "32")
    assert "step 1:" in out and "success True" in out


def test_reconstruct_example_on_a_captured_views_folder(tmp_path: Path, monkeypatch, capsys) -> None:
    views, out = tmp_path / "views", tmp_path / "recon"
    assert main(["capture", "-q", "--objects", "2", "--seed", "1", "--image-size", "96", "--out", str(views)]) == 0
    printed = _run_script(
        monkeypatch,
        capsys,
        "reconstruct_views.py",
        str(views),
        "--out",
        str(out),
        "--preset",
        str(EXAMPLES / "tiny_cpu.yaml"),
        "--set",
        "seed=2",
    )
    assert "instance 1" in printed
    for name in ("index.html", "config.yaml", "gaussians.ply", "summary.json", "scene.glb"):
        assert (out / name).is_file(), name


def test_custom_agent_example_through_dreamgrasp_eval_for_two_seeds(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(REPO)
    out = tmp_path / "eval"
    agent = "examples/custom_agent.py:make_agent"
    assert (
        main(
            [
                "eval",
                "-q",
                "--env",
                "DreamGrasp/ShelfDeclutter-v1",
                "--agent",
                agent,
                "--objects",
                "1",
                "--episodes",
                "2",
                "--image-size",
                "32",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    with (out / "episodes.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert sorted(int(r["seed"]) for r in rows) == [0, 1]
    assert {r["agent"] for r in rows} == {agent}
    assert all(r["failure"] != "error" for r in rows), [r["reason"] for r in rows]
    assert "dgViewer(" in (out / "index.html").read_text()


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("no_such_pkg.agents:make_agent", "no module named 'no_such_pkg'"),
        ("examples.custom_agent:make_agnt", "has no attribute 'make_agnt' (did you mean 'make_agent'?)"),
        ("examples.custom_agent:FRONT_APPROACH", "FRONT_APPROACH is a list, not callable"),
    ],
)
def test_bad_agent_factories_are_one_line(spec: str, message: str, tmp_path: Path, capsys, monkeypatch) -> None:
    monkeypatch.chdir(REPO)  # the module form imports from the current folder
    monkeypatch.setattr(sys, "path", list(sys.path))
    with pytest.raises(SystemExit) as exit_:
        main(["eval", "--env", "DreamGrasp/ShelfDeclutter-v1", "--agent", spec, "--out", str(tmp_path / "x")])
    assert exit_.value.code == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("dreamgrasp eval: error: --agent: ") and message in line, line
    assert not (tmp_path / "x").exists()
