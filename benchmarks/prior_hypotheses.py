"""How close each shape hypothesis of the built-in prior is to the true surface, per split.

For each scene the two views go through the `dreamgrasp_builtin_fast` preset's input path (resolution,
prior settings) and `silhouette_beliefs` is fitted once per `prior.symmetry`; each instance's belief
surface samples are scored against the true mesh (F-score at 1 cm, recon.metrics.surface_scores).
No training runs: this isolates the prior's guess from what the Gaussians make of it. `best` is the
per-instance maximum over the forced hypotheses, the most a chooser could reach.

    python benchmarks/prior_hypotheses.py --split hard --objects 2 4 6 --seeds 0 1 2 3
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

KINDS = ("rotational", "box", "prism", "mirror", "central", "hull", "auto")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--split", choices=["easy", "hard"], default="hard")
    ap.add_argument("--objects", type=int, nargs="+", default=[2, 4, 6])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    ap.add_argument("--preset", default="dreamgrasp_builtin_fast")
    ap.add_argument("--out", type=Path, default=None, help="also write the rows as JSON here")
    ap.add_argument("--no-occlusion", action="store_true", help="prior.occlusion_aware off (the region before it)")
    args = ap.parse_args(argv)

    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.perception import recon_input
    from recon.config import load_preset
    from recon.metrics import surface_samples, surface_scores
    from recon.priors.beliefs import silhouette_beliefs
    from recon.views import Workspace, make_views

    cfg = load_preset(args.preset, {"prior": {"occlusion_aware": not args.no_occlusion}})
    scores: dict[str, list[float]] = {k: [] for k in KINDS}
    rows = []
    t0 = time.perf_counter()
    for n in args.objects:
        env = gym.make(
            "DreamGrasp/ShelfDeclutter-v1", num_objects=n, object_split="test" if args.split == "easy" else args.split
        )
        for seed in args.seeds:
            obs, info = env.reset(seed=seed)
            truth = env.unwrapped.ground_truth()
            given = recon_input(obs, info)
            ws = Workspace.from_any(given.workspace)
            views, _ = make_views(given.views, given.labels)
            views = views.resized(cfg.resolution)
            true_pts = {i: surface_samples(m, seed=i) for i, m in truth.meshes().items()}
            poses = info.get("hard", {}).get("poses", ["upright"] * n)
            per = {}
            for kind in KINDS:
                prior = dataclasses.replace(cfg.prior, symmetry=kind)
                beliefs = silhouette_beliefs(views, ws, float(ws.lower[2]), prior)
                beliefs = {given.source_id(i): b for i, b in beliefs.items()}  # the env's ids, as true_pts
                per[kind] = {
                    i: (surface_scores(beliefs[i].points, p)["f_0.01"] if i in beliefs else 0.0, beliefs.get(i))
                    for i, p in true_pts.items()
                }
            for i in true_pts:
                f = {k: per[k][i][0] for k in KINDS}
                chosen = per["auto"][i][1]
                rows.append(
                    {
                        "objects": n,
                        "seed": seed,
                        "instance": info["instances"][i],
                        "pose": poses[i - 1],
                        "chosen": chosen.kind if chosen else None,
                        **{f"f_{k}": round(v, 4) for k, v in f.items()},
                    }
                )
                for k in KINDS:
                    scores[k].append(f[k])
            print(
                f"{args.split} {n} objects seed {seed}: {len(true_pts)} instances ({time.perf_counter() - t0:.0f} s)",
                file=sys.stderr,
                flush=True,
            )
        env.close()
    best = np.max([scores[k] for k in KINDS if k != "auto"], axis=0)
    print(
        f"\nBelief surface F@1cm, {args.split} split, objects {args.objects}, seeds {args.seeds} "
        f"({len(best)} instances, preset {args.preset}):\n"
    )
    print("| hypothesis | F@1cm |\n|---|---|")
    for k in KINDS:
        print(f"| {k} | {np.mean(scores[k]):.3f} |")
    print(f"| best per instance | {best.mean():.3f} |")
    chosen = [r["chosen"] for r in rows]
    print("\nauto chose: " + ", ".join(f"{k} {chosen.count(k)}" for k in sorted(set(map(str, chosen)))))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
