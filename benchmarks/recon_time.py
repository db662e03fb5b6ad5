"""Time per reconstruction stage on a 4-object two-view shelf scene from the env.

    python benchmarks/recon_time.py [--preset cgc_fast dreamgrasp_builtin_fast] [--seed 2] [--objects 4]

Prints a table (seconds per stage, ms per coarse iteration, Gaussians, instance IoU at the input
views) and writes runs/bench/recon_time.{md,json} plus the reconstruction under runs/bench/recon/.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dreamgrasp_env  # noqa: E402,F401
from recon.metrics import iou as mask_iou  # noqa: E402
from recon.pipeline import reconstruct  # noqa: E402
from recon.render import render_instance_masks  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", nargs="+", default=["cgc_fast", "dreamgrasp_builtin_fast"])
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--objects", type=int, default=4)
    args = ap.parse_args()
    env = gym.make("DreamGrasp/ShelfDeclutter-v0", num_objects=args.objects, image_size=256, object_split="test")
    obs, info = env.reset(seed=args.seed)
    env.close()
    lower, upper = np.asarray(info["shelf"]["interior_bounds"])
    views = {"rgb": obs["rgb"], "masks": obs["masks"], "K": obs["intrinsic_cv"], "cam2world": obs["cam2world"]}
    for preset in args.preset:
        time_preset(preset, views, info["labels"], lower, upper, args.seed)


def time_preset(preset: str, views: dict, labels: dict, lower, upper, seed: int) -> None:
    result = reconstruct(views, labels, {"lower": lower, "upper": upper}, preset)
    v = result.views
    W, H = v.size
    ids = render_instance_masks(result.instances, v.K, v.viewmats, W, H, result.backend).numpy()
    ious = {
        inst.id: [round(mask_iou(ids[j] == inst.id, v.masks[j].numpy() == inst.id), 3) for j in range(v.count)]
        for inst in result.instances
    }
    t = result.timings
    iters = result.config.coarse.iterations
    rows = [
        ("init (visual hull)", t["init"]), ("coarse stage", t["coarse"]), ("segmentation", t["segment"]),
        ("refinement stage", t.get("refine", 0.0)),
        ("instance TSDF export", t["export_instances"]), ("scene TSDF export", t["export_scene"]),
        ("total", t["total"]),
    ]  # fmt: skip
    refine_iters = result.config.refine.iterations
    lines = [f"preset {preset}: {iters} + {refine_iters} iterations at {W}x{H}, backend {result.backend}, "
             f"priors {result.guidance} / {result.instance_guidance}, {len(result.model)} Gaussians at the end",
             "", "| stage | s |", "|---|---|"]  # fmt: skip
    lines += [f"| {name} | {sec:.2f} |" for name, sec in rows]
    lines += ["", f"ms per coarse iteration: {1e3 * t['coarse'] / iters:.1f}"]
    if refine_iters:
        lines += [f"ms per refinement iteration: {1e3 * t['refine'] / refine_iters:.1f}"]
    lines += ["",
              "| instance | label | Gaussians | IoU view 0 | IoU view 1 |", "|---|---|---|---|---|"]  # fmt: skip
    lines += [f"| {i.id} | {i.label} | {len(i.gaussians)} | {ious[i.id][0]} | {ious[i.id][1]} |"
              for i in result.instances]  # fmt: skip
    table = "\n".join(lines)
    print(table)
    out = Path("runs/bench")
    out.mkdir(parents=True, exist_ok=True)
    (out / f"recon_time_{preset}.md").write_text(table + "\n")
    record = {"timings_s": t, "ious": ious, "preset": preset, "seed": seed, "versions": result.versions,
              "config": result.config.to_dict()}  # fmt: skip
    (out / f"recon_time_{preset}.json").write_text(json.dumps(record, indent=1))
    shutil.rmtree(out / f"recon_{preset}", ignore_errors=True)
    result.save(out / f"recon_{preset}")


if __name__ == "__main__":
    main()
