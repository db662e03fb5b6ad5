"""Time coarse and refinement iterations with full-size diffusion priors (random weights) on a GPU.

    python benchmarks/gpu_priors.py                 # full-size Zero123 / SD-1.5 architectures, gsplat on CUDA
    python benchmarks/gpu_priors.py --tiny          # toy widths: a smoke test that runs on a CPU

Builds random-weight models in the diffusers layouts (`recon.priors.random_weights`, no downloads),
saves them to a temporary folder, and runs `recon.reconstruct` with the `dreamgrasp` preset (Zero123
in both stages, text SDS per instance) for a few iterations per stage on a synthetic three-object
shelf scene, through the real loaders. Prints a table (s and ms per iteration per stage, backend,
device, peak GPU memory) and writes it to runs/bench/gpu_priors.{md,json}. This is the prepared
device check of DEVELOPERS.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the packages, when not installed


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tiny", action="store_true", help="toy model widths (a CPU smoke test)")
    ap.add_argument("--iterations", type=int, default=20, help="iterations timed per stage")
    ap.add_argument("--out", type=Path, default=Path("runs/bench"))
    args = ap.parse_args()
    import numpy as np

    from recon import load_preset, reconstruct
    from recon.priors.random_weights import build_text_sd, build_zero123
    from recon.synthetic import SHELF_WORKSPACE, demo_primitives, front_views

    cuda = torch.cuda.is_available()
    dtype = torch.float16 if cuda and not args.tiny else torch.float32
    scene = front_views(demo_primitives(), size=256)
    views = {k: scene[k] for k in ("rgb", "masks", "K", "cam2world")}
    labels = {1: "ball", 2: "box", 3: "can"}
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        size = "tiny" if args.tiny else "full"
        z = build_zero123(Path(tmp) / "zero123", size=size, dtype=dtype)
        s = build_text_sd(Path(tmp) / "sd", size=size, dtype=dtype)
        build_s = time.perf_counter() - t0
        n = args.iterations
        config = load_preset(
            "dreamgrasp",
            {
                "coarse": {"iterations": n, "feature_losses_start": n // 2},
                "refine": {"iterations": n, "dbscan_every": max(1, n // 2)},
                "segmentation": {"similarity_threshold": -1.0, "min_opacity": 0.0},  # untrained features: keep all
                "diffusion": {
                    "zero123_path": str(z),
                    "text_path": str(s),
                    "dtype": str(dtype).split(".")[1],
                    "resolution": 64 if args.tiny else 256,
                },
            },
        )
        if cuda:
            torch.cuda.reset_peak_memory_stats()
        result = reconstruct(views, labels, SHELF_WORKSPACE, config, progress=True)
    t = result.timings
    rows = [
        ("build + save random weights", build_s, None),
        ("coarse stage", t["coarse"], n),
        ("refinement stage", t.get("refine", 0.0), n),
        ("total reconstruct", t["total"], None),
    ]
    peak = torch.cuda.max_memory_allocated() / 2**30 if cuda else float("nan")
    device = torch.cuda.get_device_name() if cuda else platform.processor() or "cpu"
    size = "tiny" if args.tiny else "full-size"
    lines = [
        f"models {size} ({dtype}), rasterizer {result.backend} on {result.device} ({device}), "
        f"peak GPU memory {peak:.1f} GiB",
        "",
        "| stage | s | ms / iteration |",
        "|---|---|---|",
    ]
    lines += [f"| {name} | {sec:.2f} | {'' if it is None else f'{1e3 * sec / it:.0f}'} |" for name, sec, it in rows]
    table = "\n".join(lines)
    print(table)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "gpu_priors.md").write_text(table + "\n")
    record = {
        "rows": [{"stage": r[0], "s": r[1], "iterations": r[2]} for r in rows],
        "backend": result.backend,
        "device": device,
        "peak_gib": None if np.isnan(peak) else peak,
        "versions": result.versions,
    }
    (args.out / "gpu_priors.json").write_text(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
