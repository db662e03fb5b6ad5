"""RGB-only perception against the simulator's masks (issue 15): per-view mask IoU and cross-view association.

    python benchmarks/segmentation.py                       # 10 test-split scenes per count 2..6, seeds 1000..1009
    python benchmarks/segmentation.py --objects 4 --scenes 3 --seed0 0   # a quick look on dev seeds

Per scene the env resets with obs_mode="rgb+masks"; the segmenters see only the RGB images, the cameras
and info["shelf"]. Rows:
- each segmenter (`shelf-colour`, the default, and `foreground-components`, the trivial baseline: connected
  components of the same foreground), its masks associated across the views by `recon.association`;
- `association on simulator masks`: the simulator's masks with view 1's ids permuted, associated (the
  association alone, perfect masks).

Metrics, over true instances with at least --min-pixels visible pixels in a view:
- IoU: per view, predicted instances matched to the true ones by the Hungarian method on IoU; the mean IoU
  of the true instances (0 for one left unmatched), the share of them with IoU >= 0.5, and the predicted
  instances left unmatched (extra: fragments, ghosts);
- association: per true object shown (>= --min-pixels) in some view, right when, shown in both views, its
  matched predicted instances in the two views share an id, or, shown in one, its predicted instance's id
  is no instance of the other view (or is the one matched to its sliver there); an object the segmenter
  missed counts as wrong;
- labels: the share of non-neutral label guesses that name the true class ("beer bottle" counts as
  "bottle"), and how many guesses were neutral.
Exits 1 when the default segmenter misses a bar (IoU >= 0.90, association >= 0.98).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

BARS = {"iou": 0.90, "association": 0.98}


def association_correct(pred: np.ndarray, truth: np.ndarray, min_pixels: int) -> tuple[int, int]:
    """(right, counted) over the true objects shown in some view (module docstring)."""
    from agents.perception.segmentation import match_instances

    matches = [match_instances(pred[v], truth[v])[0] for v in range(len(truth))]
    pred_ids = [set(np.unique(p).tolist()) - {0} for p in pred]
    right = counted = 0
    for i in sorted(set(np.unique(truth).tolist()) - {0}):
        shown = [int((truth[v] == i).sum()) >= min_pixels for v in range(2)]
        if not any(shown):
            continue
        counted += 1
        if all(shown):
            right += int(i in matches[0] and i in matches[1] and matches[0][i] == matches[1][i])
        else:  # shown in one view; a sliver in the other may be paired with it or left alone, not given to another
            v = 0 if shown[0] else 1
            if i in matches[1 - v]:
                right += int(i in matches[v] and matches[v][i] == matches[1 - v][i])
            else:
                right += int(i in matches[v] and matches[v][i] not in pred_ids[1 - v])
    return right, counted


def view_ious(pred: np.ndarray, truth: np.ndarray, min_pixels: int) -> list[float]:
    """IoU of every true instance of every view with >= min_pixels pixels (0 when unmatched)."""
    from agents.perception.segmentation import match_instances

    out = []
    for v in range(len(truth)):
        _, ious = match_instances(pred[v], truth[v])
        out += [x for i, x in ious.items() if int((truth[v] == i).sum()) >= min_pixels]
    return out


def extra_instances(pred: np.ndarray, truth: np.ndarray) -> int:
    """Predicted instances (over both views) that the Hungarian matching gave no true instance: over-segmentation
    fragments and ghosts, which would become instances of their own downstream."""
    from agents.perception.segmentation import match_instances

    out = 0
    for v in range(len(truth)):
        matched = set(match_instances(pred[v], truth[v])[0].values())
        out += len(set(np.unique(pred[v]).tolist()) - {0} - matched)
    return out


def label_counts(
    labels: dict[int, str], pred: np.ndarray, truth: np.ndarray, true_labels: dict
) -> tuple[int, int, int]:
    """(right, guessed, neutral) over the predicted instances matched to a true one in the view they show most."""
    from agents.perception.segmentation import NEUTRAL_LABEL, match_instances

    def cls(name: str) -> str:
        return "bottle" if name == "beer bottle" else name

    right = guessed = neutral = 0
    owner: dict[int, int] = {}
    for v in range(len(truth)):
        for t, p in match_instances(pred[v], truth[v])[0].items():
            owner.setdefault(p, t)
    for p, t in owner.items():
        label = labels.get(p, NEUTRAL_LABEL)
        if label == NEUTRAL_LABEL:
            neutral += 1
        else:
            guessed += 1
            right += int(cls(label) == cls(str(true_labels[t])))
    return right, guessed, neutral


def main(argv: list[str] | None = None) -> int:
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.perception.segmentation import ForegroundComponents, ShelfSegmenter, guess_label
    from recon.association import associate

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", type=int, nargs="+", default=[2, 3, 4, 5, 6])
    ap.add_argument("--scenes", type=int, default=10, help="scenes per object count")
    ap.add_argument("--seed0", type=int, default=1000, help="first seed (1000: the evaluation seeds; 0: dev)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--image-size", type=int, default=256)
    ap.add_argument("--min-pixels", type=int, default=20)
    ap.add_argument("--out", default="runs/bench/segmentation")
    args = ap.parse_args(argv)
    if args.scenes < 1 or any(not 1 <= n <= 8 for n in args.objects):
        ap.error("--scenes must be >= 1 and --objects within 1..8")

    segmenters = [ShelfSegmenter(), ForegroundComponents()]
    rows = {s.name: {"ious": [], "assoc": [0, 0], "labels": [0, 0, 0], "seconds": [], "extra": 0} for s in segmenters}
    sim_row = {"assoc": [0, 0]}
    rng = np.random.default_rng(0)
    failures: list[str] = []
    scenes = 0
    for n in args.objects:
        env = gym.make(
            "DreamGrasp/ShelfDeclutter-v1",
            num_objects=n,
            object_split=args.split,
            image_size=args.image_size,
            obs_mode="rgb+masks",
        )
        for seed in range(args.seed0, args.seed0 + args.scenes):
            obs, info = env.reset(seed=seed)
            truth = obs["masks"].astype(np.int64)
            rgb, K, c2w = obs["rgb"], obs["intrinsic_cv"].astype(float), obs["cam2world"].astype(float)
            ws = np.asarray(info["shelf"]["interior_bounds"], dtype=float)
            scenes += 1
            for seg in segmenters:
                t = time.perf_counter()
                per_view = seg.segment(rgb, K, c2w, info["shelf"])
                shared = associate(per_view, rgb, K, c2w, ws).masks
                labels = {int(i): guess_label(shared, int(i)) for i in np.unique(shared) if i > 0}
                row = rows[seg.name]
                row["seconds"].append(time.perf_counter() - t)
                row["ious"] += view_ious(per_view, truth, args.min_pixels)
                row["extra"] += extra_instances(per_view, truth)
                r, c = association_correct(shared, truth, args.min_pixels)
                row["assoc"][0] += r
                row["assoc"][1] += c
                if r < c and seg is segmenters[0]:
                    failures.append(f"{n} objects seed {seed}: {c - r} of {c} objects mis-associated")
                for k, x in enumerate(label_counts(labels, shared, truth, info["labels"])):
                    row["labels"][k] += x
            ids = np.unique(truth[1])[1:]
            lut = np.zeros(int(truth.max()) + 1, dtype=np.int64)
            lut[ids] = rng.permutation(ids) + 20
            permuted = truth.copy()
            permuted[1] = lut[truth[1]]
            r, c = association_correct(associate(permuted, rgb, K, c2w, ws).masks, truth, args.min_pixels)
            sim_row["assoc"][0] += r
            sim_row["assoc"][1] += c
        env.close()

    table = []
    for name, row in rows.items():
        ious = np.array(row["ious"])
        right, guessed, neutral = row["labels"]
        table.append(
            {
                "row": name,
                "mean_iou": float(ious.mean()),
                "iou>=0.5": float((ious >= 0.5).mean()),
                "instances": len(ious),
                "extra": row["extra"],
                "association": row["assoc"][0] / max(row["assoc"][1], 1),
                "objects": row["assoc"][1],
                "label_right": right / max(guessed, 1),
                "labels_guessed": guessed,
                "labels_neutral": neutral,
                "s_per_scene": float(np.mean(row["seconds"])),
            }
        )
    table.append(
        {
            "row": "association on simulator masks (view 1 ids permuted)",
            "association": sim_row["assoc"][0] / max(sim_row["assoc"][1], 1),
            "objects": sim_row["assoc"][1],
        }
    )
    print(
        f"{scenes} scenes: objects {args.objects} x {args.scenes} seeds from {args.seed0}, split {args.split}, "
        f"{args.image_size}px, true instances with >= {args.min_pixels} visible pixels"
    )
    print(
        f"{'row':56s} {'mean IoU':>9s} {'IoU>=.5':>8s} {'inst':>5s} {'extra':>5s} {'assoc':>7s} {'objs':>5s} "
        f"{'labels ok':>9s} {'guessed':>7s} {'neutral':>7s} {'s/scene':>7s}"
    )
    for r in table:
        if "mean_iou" in r:
            print(
                f"{r['row']:56s} {r['mean_iou']:9.4f} {r['iou>=0.5']:8.3f} {r['instances']:5d} {r['extra']:5d} "
                f"{r['association']:7.4f} {r['objects']:5d} {r['label_right']:9.3f} {r['labels_guessed']:7d} "
                f"{r['labels_neutral']:7d} {r['s_per_scene']:7.2f}"
            )
        else:
            print(f"{r['row']:56s} {'':9s} {'':8s} {'':5s} {'':5s} {r['association']:7.4f} {r['objects']:5d}")
    for f in failures:
        print("  association miss:", f)
    main_row = table[0]
    ok = main_row["mean_iou"] >= BARS["iou"] and main_row["association"] >= BARS["association"]
    print(
        f"bars IoU >= {BARS['iou']}, association >= {BARS['association']}: {'PASS' if ok else 'FAIL'} "
        f"({main_row['row']})"
    )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "segmentation.json").write_text(json.dumps({"args": vars(args), "rows": table, "pass": ok}, indent=1))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
