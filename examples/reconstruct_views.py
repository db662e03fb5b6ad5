"""Reconstruct instance meshes from a captured views folder with the `recon` library, and write the report.

    dreamgrasp capture --objects 3 --seed 0 --out runs/views            # or your own folder (see recon.io)
    python examples/reconstruct_views.py runs/views --out runs/recon-example --preset cgc_fast \\
        --set coarse.iterations=200

Then open runs/recon-example/index.html in a browser (the meshes turn with the mouse).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from recon import load_preset, reconstruct
from recon.config import dump_config, parse_overrides
from recon.io import read_views_folder
from recon.report import write_recon_report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("views", type=Path, help="a views folder: cameras.json, labels.json, view<i>_rgb/_mask.png")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--preset", default="cgc_fast", help="a packaged preset or a YAML path")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config overrides")
    args = parser.parse_args()

    config = load_preset(args.preset, parse_overrides(args.set))  # a bad key, type or range: one-line error
    views, labels, workspace = read_views_folder(args.views)  # views: rgb, masks, K, cam2world arrays
    result = reconstruct(views, labels, workspace, config, progress=False)
    for inst in result.instances:
        print(f"instance {inst.id} ({inst.label}): {'lost' if inst.lost else f'{len(inst.mesh.faces)} faces'}")
    result.save(args.out, overwrite=True)  # gaussians.ply, instances/*.obj, scene.obj, summary.json, views.png
    dump_config(config, args.out / "config.yaml")
    print(f"report: {write_recon_report(args.out)}")


if __name__ == "__main__":
    main()
