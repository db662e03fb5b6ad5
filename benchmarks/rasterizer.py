"""Rasterizer speed per backend, side by side in one run.

    python benchmarks/rasterizer.py [--repeats 7] [--torch-repeats 2]

Scene (as in shared/notes-rasterizer.md): random Gaussians in a 0.4 m box seen from 1 m, scales
5 mm - 2 cm, RGB + depth + 8-dim features, one camera with a 60 degree field of view. Prints a
table of median forward and forward+backward milliseconds and the ratio to `torch`, and writes
runs/bench/rasterizer.{md,json}.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from recon.rasterize import _cpp, rasterize  # noqa: E402


def scene(n: int, size: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    means = (torch.rand(n, 3, generator=g) - 0.5) * 0.4
    means[:, 2] += 1.0
    params = {
        "means": means,
        "quats": torch.randn(n, 4, generator=g),
        "scales": torch.rand(n, 3, generator=g) * 0.015 + 0.005,
        "opacities": torch.rand(n, generator=g) * 0.9 + 0.05,
        "colors": torch.rand(n, 3, generator=g),
        "features": torch.randn(n, 8, generator=g),
    }
    f = 0.5 * size / math.tan(math.radians(30))
    cams = {
        "viewmats": torch.eye(4)[None],
        "Ks": torch.tensor([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])[None],
        "width": size,
        "height": size,
    }
    return params, cams


def time_backend(backend: str, n: int, size: int, repeats: int) -> tuple[float, float]:
    params, cams = scene(n, size)
    leaves = {k: v.clone().requires_grad_() for k, v in params.items()}
    fwd, total = [], []
    for _ in range(repeats + 1):  # the first call warms up (and builds the extension)
        t0 = time.perf_counter()
        out = rasterize(**leaves, **cams, backend=backend)
        t1 = time.perf_counter()
        (out.rgb.sum() + out.depth.sum() + out.features.sum()).backward()
        t2 = time.perf_counter()
        fwd.append(t1 - t0)
        total.append(t2 - t0)
        for v in leaves.values():
            v.grad = None
    med = lambda xs: sorted(xs[1:])[len(xs[1:]) // 2] * 1e3  # noqa: E731
    return med(fwd), med(total)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--torch-repeats", type=int, default=2)
    args = ap.parse_args()
    backends = ["torch"] + (["cpp"] if _cpp.load() is not None else [])
    if torch.cuda.is_available():
        backends.append("gsplat")
    rows = []
    for n in (10_000, 30_000):
        for size in (128, 256):
            result = {}
            for b in backends:
                reps = args.torch_repeats if b == "torch" else args.repeats
                result[b] = time_backend(b, n, size, reps)
            for b in backends:
                f, t = result[b]
                speedup = round(result["torch"][1] / t, 1)
                rows.append(
                    {
                        "gaussians": n,
                        "px": size,
                        "backend": b,
                        "fwd_ms": round(f, 1),
                        "fwd_bwd_ms": round(t, 1),
                        "speedup_vs_torch": speedup,
                    }
                )
    lines = [
        "| Gaussians | px | backend | fwd ms | fwd+bwd ms | fwd+bwd speed-up vs torch |",
        "|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['gaussians']} | {r['px']} | {r['backend']} | {r['fwd_ms']} | {r['fwd_bwd_ms']} | "
        f"{r['speedup_vs_torch']}x |"
        for r in rows
    ]
    table = "\n".join(lines)
    print(table)
    out = Path("runs/bench")
    out.mkdir(parents=True, exist_ok=True)
    (out / "rasterizer.md").write_text(table + "\n")
    meta = {
        "rows": rows,
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
        "repeats": args.repeats,
    }
    (out / "rasterizer.json").write_text(json.dumps(meta, indent=1))


if __name__ == "__main__":
    main()
