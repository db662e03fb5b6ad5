"""The built wheel works on its own, away from the source tree: its package data (recon presets, the
rasterizer's C++ source, protocol scene files, the reports' three.js bundle) ships, and `dreamgrasp
capture` + `dreamgrasp reconstruct --preset cgc_fast` (a few iterations, via a preset that inherits
`base: cgc_fast`) run.

The wheel is installed with --no-deps into a private folder put first on PYTHONPATH, and the
commands run from a temporary working directory, so neither the repository's files nor its editable
install can stand in for what the wheel holds.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    work = tmp_path_factory.mktemp("wheel")
    wheels = work / "dist"
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(wheels), str(ROOT)],
        capture_output=True,
        text=True,
    )
    if build.returncode != 0:
        pytest.fail(f"pip wheel failed: {build.stderr[-2000:]}")
    (wheel,) = wheels.glob("dreamgrasp-*.whl")
    site = work / "site"
    inst = subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)],
        capture_output=True,
        text=True,
    )
    if inst.returncode != 0:
        pytest.fail(f"pip install of the wheel failed: {inst.stderr[-2000:]}")
    return site


def _run(site: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site)}
    code = "import sys; from agents.cli import main; sys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, env=env, capture_output=True, text=True)


def test_the_wheel_imports_from_its_own_files_and_ships_its_data(installed: Path, tmp_path: Path) -> None:
    code = (
        "import json, agents, recon, dreamgrasp_env\n"
        "from recon.config import preset_dir\n"
        "from agents.evaluation.protocols import load_published, get_protocol\n"
        "from recon.report import three_bundle\n"
        "print(json.dumps({'files': [m.__file__ for m in (agents, recon, dreamgrasp_env)],\n"
        "  'three': len(three_bundle()), 'three_head': three_bundle()[:40],\n"
        "  'presets': sorted(p.name for p in preset_dir().iterdir()),\n"
        "  'scenes': len(load_published(get_protocol('declutter-2'))['scenes'])}))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(installed)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert all(f.startswith(str(installed)) for f in info["files"]), info["files"]
    assert "cgc_fast.yaml" in info["presets"] and "dreamgrasp_builtin_fast.yaml" in info["presets"]
    assert info["scenes"] == 50
    assert info["three"] > 500_000 and info["three_head"].startswith("/*! three.js"), info["three_head"]


def test_installed_cli_captures_and_reconstructs_with_cgc_fast(installed: Path, tmp_path: Path) -> None:
    cap = _run(installed, tmp_path, "capture", "--seed", "0", "--objects", "2", "--image-size", "64", "--out", "views")
    assert cap.returncode == 0, cap.stderr[-2000:]
    preset = tmp_path / "few.yaml"
    preset.write_text("base: cgc_fast\nresolution: 64\nmodel: {num_gaussians: 1500}\ncoarse: {iterations: 5}\n")
    rec = _run(installed, tmp_path, "reconstruct", "--input", "views", "--preset", str(preset), "--out", "recon")
    assert rec.returncode == 0, rec.stderr[-3000:]
    summary = json.loads((tmp_path / "recon" / "summary.json").read_text())
    assert summary, "reconstruct wrote an empty summary"
    bad = _run(installed, tmp_path, "reconstruct", "--input", "nowhere", "--preset", "cgc_fast", "--out", "r2")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr and not (tmp_path / "r2").exists()
