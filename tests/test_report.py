"""The HTML reports (issue 18): a reconstruction's and a recon-bench run's index.html, opened from the file system
in headless Chromium (Debian's package; `.ci/run` installs it), show the meshes: the 3D area is not uniform."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from agents.cli import main
from recon.config import load_preset
from recon.report import VIEWER_BACKGROUND, ViewerMesh, simplify, viewer_data

REPO = Path(__file__).resolve().parents[1]
TINY = str(REPO / "examples" / "tiny_cpu.yaml")  # seconds on a CPU
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium not found (Debian package chromium; .ci/run installs it)"
)
BACKGROUND = tuple(int(VIEWER_BACKGROUND[i : i + 2], 16) for i in (1, 3, 5))


def screenshot(page: Path, png: Path, tmp: Path) -> np.ndarray:
    """The page as headless Chromium draws it, opened as a file:// URL (no server), 1280 x 1000."""
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp / 'chromium-profile'}",
        "--window-size=1280,1000",
        "--virtual-time-budget=5000",
        f"--screenshot={png}",
        page.resolve().as_uri(),
    ]
    subprocess.run(cmd, capture_output=True, timeout=120, check=False)
    assert png.is_file(), f"chromium wrote no screenshot of {page}"
    return np.asarray(Image.open(png).convert("RGB"))


def viewer_area(img: np.ndarray) -> tuple[np.ndarray, float]:
    """The 3D view's box (found by the canvas's background colour) and the share of it that is not background."""
    bg = np.all(img == np.array(BACKGROUND, dtype=np.uint8), axis=-1)
    assert bg.sum() > 20000, "no 3D view (canvas background) in the screenshot"
    ys, xs = np.nonzero(bg)
    box = img[ys.min() : ys.max() + 1, xs.min() : xs.max() + 1]
    drawn = ~np.all(box == np.array(BACKGROUND, dtype=np.uint8), axis=-1)
    return box, float(drawn.mean())


def assert_meshes_drawn(img: np.ndarray, what: str) -> dict:
    box, drawn = viewer_area(img)
    colours = len(np.unique(box.reshape(-1, 3), axis=0))
    stats = {"box": box.shape[:2], "drawn_share": round(drawn, 4), "std": float(box.std()), "colours": colours}
    assert drawn > 0.002 and colours > 20 and box.std() > 3.0, f"{what}: the 3D area is uniform: {stats}"
    return stats


@pytest.fixture(scope="module")
def recon_run(tmp_path_factory) -> Path:
    tmp = tmp_path_factory.mktemp("recon_report")
    views = str(tmp / "views")
    assert main(["capture", "-q", "--objects", "2", "--seed", "0", "--image-size", "96", "--out", views]) == 0
    assert (
        main(["reconstruct", "-q", "--input", views, "--preset", TINY, "--set", "seed=1", "--out", str(tmp / "recon")])
        == 0
    )
    return tmp / "recon"


def test_reconstruct_writes_a_self_contained_report_and_the_resolved_config(recon_run: Path) -> None:
    page = (recon_run / "index.html").read_text()
    assert "dgViewer(" in page and "data:image/png;base64," in page
    assert "http://" not in page and "https://" not in page  # nothing to fetch: opens offline
    config = load_preset(recon_run / "config.yaml")  # the saved config is a preset that loads back
    assert config.seed == 1 and config.coarse.iterations == 60
    assert json.loads((recon_run / "summary.json").read_text())["config"]["seed"] == 1
    glb = trimesh.load(recon_run / "scene.glb", force="scene")
    assert len(glb.geometry) >= 1


def test_gaussians_ply_has_the_standard_3dgs_attribute_names(recon_run: Path) -> None:
    """What 3DGS viewers read by name (SH degree 0: no f_rest_*), then the instance features."""
    raw = (recon_run / "gaussians.ply").read_bytes()
    header = raw[: raw.index(b"end_header")].decode().splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    names = [line.split()[-1] for line in header if line.startswith("property float ")]
    standard = [
        "x",
        "y",
        "z",
        "nx",
        "ny",
        "nz",
        "f_dc_0",
        "f_dc_1",
        "f_dc_2",
        "opacity",
        "scale_0",
        "scale_1",
        "scale_2",
        "rot_0",
        "rot_1",
        "rot_2",
        "rot_3",
    ]
    assert names[: len(standard)] == standard and all(n.startswith("feat_") for n in names[len(standard) :])


@needs_chromium
def test_reconstruction_report_shows_the_meshes_in_chromium(recon_run: Path, tmp_path: Path) -> None:
    stats = assert_meshes_drawn(screenshot(recon_run / "index.html", tmp_path / "recon.png", tmp_path), "recon")
    print("recon report 3D area:", stats)


@needs_chromium
def test_recon_bench_report_shows_the_meshes_in_chromium(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    assert (
        main(
            [
                "recon-bench",
                "-q",
                "--preset",
                TINY,
                "--set",
                "seed=1",
                "--objects",
                "2",
                "--scenes",
                "1",
                "--image-size",
                "32",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    rows = (out / "scenes.csv").read_text()
    assert "tiny_cpu+set" in rows and not (out / "presets").exists()  # the scenes got the config itself
    assert json.loads((out / "config.json").read_text())["recon"]["seed"] == 1
    assert load_preset(out / "recon_config.yaml").seed == 1
    assert list((out / "pictures").glob("*.glb"))
    stats = assert_meshes_drawn(screenshot(out / "index.html", tmp_path / "bench.png", tmp_path), "recon-bench")
    print("recon-bench report 3D area:", stats)


def test_viewer_simplifies_large_meshes_within_the_budget() -> None:
    sphere = trimesh.creation.icosphere(subdivisions=6)  # 81920 faces
    small = simplify(sphere, 5000)
    assert len(small.faces) <= 5000 and len(small.faces) > 500
    assert np.allclose(small.bounds, sphere.bounds, atol=0.05)
    data = viewer_data([ViewerMesh("ball", sphere, (1, 2, 3))], max_faces=4000)
    assert len(data["meshes"][0]["f"]) // 3 <= 4000
