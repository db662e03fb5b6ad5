"""The HTML reports (issue 18): a reconstruction's and a recon-bench run's index.html, opened from the file system
in headless Chromium (Debian's package; `.ci/run` installs it), show the meshes: the 3D area is not uniform.

The 3D view is three.js on WebGL; headless Chromium draws it with SwiftShader (a CPU WebGL), so the pixel tests check
what a browser draws: known boxes in known colours where they belong, a group hidden by default not drawn, and a
depth buffer (a box inside another is hidden)."""

from __future__ import annotations

import base64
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
from recon.report import (
    NO_WEBGL,
    VIEWER_BACKGROUND,
    ViewerMesh,
    glb_bytes,
    load_meshes_glb,
    page_html,
    simplify,
    three_bundle,
    viewer_data,
    viewer_html,
)

REPO = Path(__file__).resolve().parents[1]
TINY = str(REPO / "examples" / "tiny_cpu.yaml")  # seconds on a CPU
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(
    CHROMIUM is None, reason="headless Chromium not found (Debian package chromium; .ci/run installs it)"
)
BACKGROUND = tuple(int(VIEWER_BACKGROUND[i : i + 2], 16) for i in (1, 3, 5))


def chromium(page: Path, tmp: Path, *args: str, webgl: bool = True) -> subprocess.CompletedProcess:
    """Headless Chromium on the page as a file:// URL (no server). WebGL through SwiftShader, Chromium's CPU
    renderer (no GPU needed; `--enable-unsafe-swiftshader` is what lets it serve WebGL), or with WebGL switched off
    (`webgl=False`) to see the fallback."""
    gl = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--enable-webgl", "--ignore-gpu-blocklist"]
    cmd = [
        CHROMIUM,
        "--headless",
        "--no-sandbox",
        *(gl if webgl else ["--disable-webgl", "--disable-3d-apis"]),
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp / 'chromium-profile'}",
        "--window-size=1280,1000",
        "--virtual-time-budget=5000",
        *args,
        page.resolve().as_uri(),
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


def screenshot(page: Path, png: Path, tmp: Path, webgl: bool = True) -> np.ndarray:
    """The page as headless Chromium draws it, 1280 x 1000."""
    chromium(page, tmp, f"--screenshot={png}", webgl=webgl)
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
    assert page.count(three_bundle()) == 1  # three.js inlined once
    # nothing to fetch: opens offline (three.js names the XHTML namespace, an identifier it never fetches)
    offline = page.replace("http://www.w3.org/1999/xhtml", "")
    assert "http://" not in offline and "https://" not in offline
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


RED, GREEN, BLUE = (255, 0, 0), (0, 255, 0), (0, 0, 255)


def cube(extents, at) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(at)
    return mesh


def near(box: np.ndarray, rgb: tuple[int, int, int]) -> np.ndarray:
    """Pixels of a saturated primary `rgb` however lit: its full channels bright, its empty ones far darker."""
    px = box.astype(float)
    on, off = [k for k in range(3) if rgb[k]], [k for k in range(3) if not rgb[k]]
    low = px[..., on].min(axis=-1)
    return (low > 60) & np.all(px[..., off] < 0.3 * low[..., None], axis=-1)


def view_page(tmp: Path, meshes: list[ViewerMesh], name: str = "view") -> Path:
    page = tmp / f"{name}.html"
    page.write_text(page_html(name, "", [viewer_html("v3d", meshes, caption=name, glb_file="scene.glb")]))
    return page


def three_groups(truth_visible: bool) -> list[ViewerMesh]:
    """Boxes on a shelf board: red at +y and blue at -y (predicted), green above them (ground truth)."""
    return [
        ViewerMesh("red", cube([0.1, 0.1, 0.1], [0.6, 0.15, 0.05]), RED, "predicted"),
        ViewerMesh("blue", cube([0.1, 0.1, 0.1], [0.6, -0.15, 0.05]), BLUE, "predicted"),
        ViewerMesh("green", cube([0.08, 0.08, 0.08], [0.6, 0.0, 0.3]), GREEN, "ground truth", truth_visible),
        ViewerMesh("board", cube([0.4, 0.6, 0.01], [0.6, 0.0, -0.005]), (150, 156, 168), "shelf"),
    ]


def test_viewer_embeds_the_meshes_as_a_glb_in_write_glb_layout(tmp_path: Path) -> None:
    meshes = three_groups(False)
    html_ = viewer_html("v3d", meshes)
    glb = base64.b64decode(html_.split('dgViewer("v3d", "')[1].split('"')[0])
    (tmp_path / "v.glb").write_bytes(glb)
    back = load_meshes_glb(tmp_path / "v.glb")
    assert [(m.group, m.name, m.visible, m.colour) for m in back] == [
        (m.group, m.name, m.visible, m.colour) for m in meshes
    ]
    assert glb_bytes(meshes)[:4] == b"glTF"
    assert len(three_bundle()) < 1_100_000 and "</script" not in three_bundle()
    assert "DGThree" not in page_html("t", "", ["<p>no 3D view</p>"])  # three.js only where a page has a view


@needs_chromium
def test_viewer_draws_known_boxes_where_they_are(tmp_path: Path) -> None:
    """From the robot side (-x) a little above: +y is on the left, higher z higher up; every group drawn."""
    box, _ = viewer_area(screenshot(view_page(tmp_path, three_groups(True)), tmp_path / "a.png", tmp_path))
    masks = {c: near(box, c) for c in (RED, GREEN, BLUE)}
    counts = {c: int(m.sum()) for c, m in masks.items()}
    assert all(n > 300 for n in counts.values()), counts
    col = {c: np.nonzero(m)[1].mean() for c, m in masks.items()}
    row = {c: np.nonzero(m)[0].mean() for c, m in masks.items()}
    assert col[RED] < col[GREEN] < col[BLUE], col
    assert row[GREEN] < min(row[RED], row[BLUE]), row


@needs_chromium
def test_viewer_does_not_draw_a_group_hidden_at_first(tmp_path: Path) -> None:
    box, _ = viewer_area(screenshot(view_page(tmp_path, three_groups(False)), tmp_path / "b.png", tmp_path))
    assert near(box, RED).sum() > 300 and near(box, BLUE).sum() > 300
    assert near(box, GREEN).sum() < 10, "the ground-truth group is hidden at first, yet its colour is drawn"
    # tick the ground-truth group's box and untick the predicted group's, as a user would (once the legend is built)
    heads = "const heads = document.querySelectorAll('#v3d-legend input.group'); heads[0].click(); heads[1].click();"
    page = with_script(view_page(tmp_path, three_groups(False)), "toggled", heads)
    box, _ = viewer_area(screenshot(page, tmp_path / "t.png", tmp_path))
    assert near(box, GREEN).sum() > 300 and near(box, RED).sum() < 10 and near(box, BLUE).sum() < 10


def with_script(page: Path, name: str, js: str) -> Path:
    """A copy of the page that runs `js` once the viewer has built its legend (after the GLB loaded)."""
    out = page.with_name(f"{name}.html")
    wait = f"""<script>(function go() {{
      if (!document.querySelector('#v3d-legend input')) return setTimeout(go, 50);
      {js}
    }})();</script></body>"""
    out.write_text(page.read_text().replace("</body>", wait))
    return out


@needs_chromium
def test_viewer_zooms_with_the_wheel_and_double_click_resets_it(tmp_path: Path) -> None:
    page = view_page(tmp_path, three_groups(True))
    wheel = "const c = document.querySelector('#v3d canvas'); for (let i = 0; i < 5; i++) c.dispatchEvent("
    wheel += "new WheelEvent('wheel', {deltaY: -300, clientX: 360, clientY: 220, bubbles: true, cancelable: true}));"
    reset = "c.dispatchEvent(new MouseEvent('dblclick', {bubbles: true}));"
    counts = {}
    for name, js in (("home", ""), ("zoomed", wheel), ("reset", wheel + reset)):
        box, _ = viewer_area(screenshot(with_script(page, name, js), tmp_path / f"{name}.png", tmp_path))
        counts[name] = int(near(box, RED).sum())
    assert counts["zoomed"] > 1.5 * counts["home"] and abs(counts["reset"] - counts["home"]) < 0.02 * counts["home"], (
        counts
    )


@needs_chromium
def test_viewer_has_a_depth_buffer(tmp_path: Path) -> None:
    """A red box inside a blue one is hidden. A flat red bar through a taller wall (blue, a green cap on top) shows
    in front of the wall and behind it, and never over the cap, which is higher than the bar: painting whole
    triangles far to near (the Canvas-2D viewer before three.js) drew the bar over 9 % of the cap."""
    nested = [
        ViewerMesh("outer", cube([0.3, 0.3, 0.3], [0.6, 0.0, 0.15]), BLUE, "big"),
        ViewerMesh("inner", cube([0.12, 0.12, 0.12], [0.6, 0.0, 0.15]), RED, "small"),
    ]
    box, _ = viewer_area(screenshot(view_page(tmp_path, nested, "nested"), tmp_path / "n.png", tmp_path))
    assert near(box, BLUE).sum() > 3000 and near(box, RED).sum() < 10

    def cross(bar: bool) -> list[ViewerMesh]:  # the board frames the view with or without the bar
        return [
            ViewerMesh("board", cube([0.6, 0.6, 0.01], [0.6, 0.0, -0.005]), (150, 156, 168), "board"),
            ViewerMesh("wall", cube([0.08, 0.5, 0.095], [0.6, 0.0, 0.0475]), BLUE, "wall"),
            ViewerMesh("cap", cube([0.08, 0.5, 0.005], [0.6, 0.0, 0.0975]), GREEN, "wall"),
            ViewerMesh("bar", cube([0.5, 0.06, 0.06], [0.6, 0.0, 0.05]), RED, "bar", bar),
        ]

    alone, _ = viewer_area(screenshot(view_page(tmp_path, cross(False), "wall"), tmp_path / "w.png", tmp_path))
    box, _ = viewer_area(screenshot(view_page(tmp_path, cross(True), "cross"), tmp_path / "c.png", tmp_path))
    red, wall = near(box, RED), near(box, BLUE) | near(box, GREEN)
    cap, cap_alone = int(near(box, GREEN).sum()), int(near(alone, GREEN).sum())
    assert red.sum() > 300 and wall.sum() > 1000 and cap_alone > 1000
    rows, wall_rows = np.nonzero(red)[0], np.nonzero(wall)[0]
    assert rows.min() < wall_rows.min() and rows.max() > wall_rows.max(), "the bar shows on one side of the wall"
    assert cap >= 0.97 * cap_alone, f"the bar is drawn over the wall's cap, which is higher: {cap} of {cap_alone}"


@needs_chromium
def test_viewer_legend_has_a_toggle_per_group_and_without_webgl_says_so(tmp_path: Path) -> None:
    page = view_page(tmp_path, three_groups(False))
    dom = chromium(page, tmp_path, "--dump-dom").stdout
    assert dom.count('type="checkbox"') == 4 + 3 and dom.count('class="group"') == 3, dom[-3000:]
    fallback = f"<p>{NO_WEBGL}; the meshes are in scene.glb</p>"
    assert "<canvas" in dom and fallback not in dom
    dom = chromium(page, tmp_path, "--dump-dom", webgl=False).stdout
    assert fallback in dom and "<canvas" not in dom
