"""Time per reconstruction stage on a 4-object two-view shelf scene from the env.

    python benchmarks/recon_time.py [--preset cgc_fast dreamgrasp_builtin_fast dreamgrasp_builtin_300] [--seed 2]
                                    [--objects 4]

Prints a table (wall and process-CPU seconds per stage, ms per iteration, Gaussians, instance IoU at
the input views) and writes runs/bench/recon_time_<preset>.{md,json} plus the reconstruction under
runs/bench/recon_<preset>/.

How loaded the machine was goes with every number: the load average before and after, and per stage
the CPU seconds the process got (on 2 cores a stage that had both is near 2x its wall seconds). OpenMP
waits passively unless OMP_WAIT_POLICY says otherwise: its default spin-wait made the same run 4x
slower in wall time (568 s against 140 s) while another process kept the two cores busy.

The C++ rasterizer is built (or loaded from its cache) before the first preset is timed, and the seconds
that took are printed apart: a first build is about 30 s of compiling, which otherwise lands in the first
preset's first coarse iteration.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch (OpenMP) is loaded

import argparse  # noqa: E402
import json  # noqa: E402
import shutil  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import dreamgrasp_env  # noqa: E402,F401
from recon.metrics import iou as mask_iou  # noqa: E402
from recon.pipeline import reconstruct  # noqa: E402
from recon.rasterize import _cpp  # noqa: E402
from recon.render import render_instance_masks  # noqa: E402

STAGES = [
    ("init (beliefs, Gaussians)", "init"),
    ("coarse stage", "coarse"),
    ("segmentation", "segment"),
    ("refinement stage", "refine"),
    ("instance TSDF export", "export_instances"),
    ("scene TSDF export", "export_scene"),
    ("total", "total"),
]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--preset", nargs="+", default=["cgc_fast", "dreamgrasp_builtin_fast"])
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--objects", type=int, default=4)
    args = ap.parse_args()
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=args.objects, image_size=256, object_split="test")
    obs, info = env.reset(seed=args.seed)
    env.close()
    lower, upper = np.asarray(info["shelf"]["interior_bounds"])
    views = {"rgb": obs["rgb"], "masks": obs["masks"], "K": obs["intrinsic_cv"], "cam2world": obs["cam2world"]}
    t = time.perf_counter()
    built = _cpp.load() is not None
    print(f"C++ rasterizer {'loaded' if built else 'unavailable'} in {time.perf_counter() - t:.1f} s (not timed below)")
    for preset in args.preset:
        time_preset(preset, views, info["labels"], lower, upper, args.seed)


def load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def time_preset(preset: str, views: dict, labels: dict, lower, upper, seed: int) -> None:
    load_before = load()
    result = reconstruct(views, labels, {"lower": lower, "upper": upper}, preset)
    load_after = load()
    v = result.views
    W, H = v.size
    ids = render_instance_masks(result.instances, v.K, v.viewmats, W, H, result.backend).numpy()
    ious = {
        inst.id: [round(mask_iou(ids[j] == inst.id, v.masks[j].numpy() == inst.id), 3) for j in range(v.count)]
        for inst in result.instances
    }
    t, cpu = result.timings, result.cpu_timings
    iters = result.coarse.iterations
    refine_iters = 0 if result.refine is None else result.refine.iterations
    cfg = result.config
    lines = [
        f"preset {preset}: {iters} (of {cfg.coarse.iterations}) + {refine_iters} (of {cfg.refine.iterations}) "
        f"iterations at {W}x{H}, init {cfg.model.init}, backend {result.backend}, priors {result.guidance} / "
        f"{result.instance_guidance}, {len(result.model)} Gaussians at the end",
        f"load average (1, 5, 15 min) before {load_before}, after {load_after}; "
        f"OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY')}, {os.cpu_count()} CPUs",
        "",
        "| stage | wall s | CPU s |",
        "|---|---|---|",
    ]
    lines += [f"| {name} | {t.get(key, 0.0):.2f} | {cpu.get(key, 0.0):.2f} |" for name, key in STAGES]
    lines += ["", f"ms per coarse iteration: {1e3 * t['coarse'] / max(iters, 1):.1f}"]
    if refine_iters:
        lines += [f"ms per refinement iteration: {1e3 * t['refine'] / refine_iters:.1f}"]
    lines += ["", "| instance | label | Gaussians | IoU view 0 | IoU view 1 |", "|---|---|---|---|---|"]
    lines += [
        f"| {i.id} | {i.label} | {len(i.gaussians)} | {ious[i.id][0]} | {ious[i.id][1]} |" for i in result.instances
    ]
    table = "\n".join(lines)
    print(table)
    out = Path("runs/bench")
    out.mkdir(parents=True, exist_ok=True)
    preset = Path(preset).stem if preset.endswith((".yaml", ".yml")) else preset  # a preset file: its name
    (out / f"recon_time_{preset}.md").write_text(table + "\n")
    record = {
        "timings_s": t,
        "cpu_timings_s": cpu,
        "load_before": load_before,
        "load_after": load_after,
        "ious": ious,
        "preset": preset,
        "seed": seed,
        "versions": result.versions,
        "config": result.config.to_dict(),
    }
    (out / f"recon_time_{preset}.json").write_text(json.dumps(record, indent=1))
    shutil.rmtree(out / f"recon_{preset}", ignore_errors=True)
    result.save(out / f"recon_{preset}")


if __name__ == "__main__":
    main()
