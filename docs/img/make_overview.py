"""Draw docs/img/overview.png: a scene's two input views, the instance meshes reconstructed from them, and the
third-person frames of the DreamGrasp agent clearing that shelf (the README's picture).

    dreamgrasp capture --seed 2 --objects 4 --out runs/overview/views
    dreamgrasp reconstruct --input runs/overview/views --preset dreamgrasp_agent_fast --out runs/overview/recon
    make demo                                  # runs/demo/ShelfDeclutter-v1: the same scene (seed 2, 4 test objects)
    python docs/img/make_overview.py --views runs/overview/views --recon runs/overview/recon --demo runs/demo
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import trimesh  # noqa: E402
from matplotlib.colors import to_rgb  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

COLOURS = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4"]


def _meshes(ax, recon: Path) -> None:
    """Instance meshes (not hulls), shaded by a fixed light, seen from the front cameras' side."""
    light = np.array([0.6, -0.3, 0.75]) / np.linalg.norm([0.6, -0.3, 0.75])
    paths = sorted(p for p in (recon / "instances").glob("*.obj") if not p.stem.endswith("_hull"))
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for k, path in enumerate(paths):
        mesh = trimesh.load(path, force="mesh")
        shade = 0.35 + 0.65 * np.clip(np.abs(mesh.face_normals @ light), 0, 1)
        faces = mesh.vertices[mesh.faces]
        colour = np.asarray(to_rgb(COLOURS[k % len(COLOURS)]))
        ax.add_collection3d(Poly3DCollection(faces, facecolors=shade[:, None] * colour, edgecolor="none"))
        lo, hi = np.minimum(lo, mesh.bounds[0]), np.maximum(hi, mesh.bounds[1])
        label = path.stem.split("_", 1)[1].replace("_", " ")
        ax.text(*(mesh.bounds[1] + [0, 0, 0.01]), label, fontsize=7, color=COLOURS[k % len(COLOURS)])
    centre, half = (lo + hi) / 2, float(np.max(hi - lo)) / 2 * 0.62
    for setter, c in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), centre, strict=True):
        setter(c - half, c + half)
    ax.view_init(elev=15, azim=180)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=Path, required=True, help="a `dreamgrasp capture` folder")
    parser.add_argument("--recon", type=Path, required=True, help="a `dreamgrasp reconstruct` folder of those views")
    parser.add_argument("--demo", type=Path, required=True, help="a `dreamgrasp demo` folder")
    parser.add_argument("--out", type=Path, default=Path(__file__).with_name("overview.png"))
    args = parser.parse_args(argv)
    frames = sorted((args.demo / "ShelfDeclutter-v1").glob("step*_third_person.png"))
    if not frames:
        parser.error(f"--demo: no step*_third_person.png in {args.demo / 'ShelfDeclutter-v1'}")
    fig = plt.figure(figsize=(12, 5.2), dpi=100)
    grid = fig.add_gridspec(2, len(frames), height_ratios=[1.25, 1], hspace=0.08, wspace=0.04)
    top = grid[0, :].subgridspec(1, 3, width_ratios=[1, 1, 1.15], wspace=0.03)
    for v in range(2):
        ax = fig.add_subplot(top[0, v])
        ax.imshow(plt.imread(args.views / f"view{v}_rgb.png"))
        ax.set_title(f"input view {v}", fontsize=9)
        ax.set_axis_off()
    ax = fig.add_subplot(top[0, 2], projection="3d")
    _meshes(ax, args.recon)
    ax.set_title("reconstructed instances (dreamgrasp_agent_fast)", fontsize=9)
    for k, frame in enumerate(frames):
        ax = fig.add_subplot(grid[1, k])
        ax.imshow(plt.imread(frame))
        ax.set_title("start" if k == 0 else f"after pick {k}", fontsize=8)
        ax.set_axis_off()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, bbox_inches="tight", dpi=100)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
