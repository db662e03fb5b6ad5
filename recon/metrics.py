"""Recognition metrics (paper Section 5.1, Appendix E): depth accuracy and instance mask IoU.

Depth maps are metric z-depths with 0 where there is no object. A pixel counts when the ground
truth or the prediction has an object there; it is correct when both have one and the depth error
is under the threshold. `relative=True` compares |d_pred - d_gt| / d_gt with the threshold (the
primary number), `relative=False` compares |d_pred - d_gt| in metres.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

THRESHOLDS = (0.05, 0.10, 0.20)


def depth_accuracy(pred: np.ndarray, gt: np.ndarray, threshold: float, relative: bool = True) -> float:
    """Fraction of object pixels (in either map) whose predicted depth is within the threshold; NaN if none."""
    pred, gt = np.asarray(pred, dtype=float), np.asarray(gt, dtype=float)
    if pred.shape != gt.shape:
        raise ValueError(f"depth maps differ in shape: {pred.shape} vs {gt.shape}")
    has_pred, has_gt = pred > 0, gt > 0
    considered = has_pred | has_gt
    if not considered.any():
        return float("nan")
    both = has_pred & has_gt
    err = np.abs(pred - gt)
    if relative:
        err = np.where(has_gt, err / np.where(has_gt, gt, 1.0), np.inf)
    correct = both & (err < threshold)
    return float(correct.sum() / considered.sum())


def iou(a: np.ndarray, b: np.ndarray) -> float:
    """IoU of two boolean masks; NaN when both are empty."""
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else float("nan")


def match_instances(pred_ids: np.ndarray, gt_ids: np.ndarray) -> dict[int, int]:
    """Ground-truth id -> predicted id by bipartite matching on IoU summed over views (id images [V,H,W])."""
    gts = [int(i) for i in np.unique(gt_ids) if i > 0]
    preds = [int(i) for i in np.unique(pred_ids) if i > 0]
    if not gts or not preds:
        return {}
    score = np.array([[np.nan_to_num(iou(gt_ids == g, pred_ids == p)) for p in preds] for g in gts])
    rows, cols = linear_sum_assignment(-score)
    return {gts[r]: preds[c] for r, c in zip(rows, cols, strict=True) if score[r, c] > 0}


def instance_ious(pred_ids: np.ndarray, gt_ids: np.ndarray, mapping: dict[int, int] | None = None) -> dict[int, float]:
    """Per ground-truth instance: mean over views (where either mask is non-empty) of the mask IoU."""
    if mapping is None:
        mapping = {int(i): int(i) for i in np.unique(gt_ids) if i > 0}
    out = {}
    for g in (int(i) for i in np.unique(gt_ids) if i > 0):
        p = mapping.get(g)
        per_view = [
            iou(gt_ids[v] == g, (pred_ids[v] == p) if p is not None else np.zeros_like(gt_ids[v], bool))
            for v in range(gt_ids.shape[0])
        ]
        vals = [x for x in per_view if not np.isnan(x)]
        out[g] = float(np.mean(vals)) if vals else float("nan")
    return out


# -- surface metrics (tight: millimetres, not the relative 7.5 cm of delta 0.05 at 1.5 m) -----------------------

SURFACE_THRESHOLDS = (0.01, 0.02)  # F-score radii, metres
CHAMFER_CAP_M = 0.05  # an unmatched or lost instance, and any worse one, scores this Chamfer-L1
SURFACE_SAMPLES = 10000


def surface_samples(mesh, count: int = SURFACE_SAMPLES, seed: int = 0) -> np.ndarray:
    """[count, 3] points drawn uniformly by area on a trimesh mesh's faces ([0, 3] for an empty mesh)."""
    if mesh is None or len(mesh.faces) == 0:
        return np.zeros((0, 3))
    import trimesh

    pts, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return np.asarray(pts, dtype=float)


def surface_scores(
    pred_pts: np.ndarray, gt_pts: np.ndarray, thresholds=SURFACE_THRESHOLDS, cap: float = CHAMFER_CAP_M
) -> dict[str, float]:
    """Chamfer-L1 (mean of the two mean nearest-neighbour distances, metres, capped) and F-score per threshold.

    Precision at t: share of predicted points within t of the true surface; recall: share of true points
    within t of the prediction; F = 2PR / (P + R). An empty prediction scores F 0 and the cap.
    """
    from scipy.spatial import cKDTree

    out = {}
    if len(pred_pts) == 0 or len(gt_pts) == 0:
        out["chamfer"] = cap
        out.update({f"f_{t:.2f}": 0.0 for t in thresholds})
        return out
    d_pred = cKDTree(gt_pts).query(pred_pts)[0]  # accuracy: prediction -> truth
    d_gt = cKDTree(pred_pts).query(gt_pts)[0]  # completeness: truth -> prediction
    out["chamfer"] = float(min(0.5 * (d_pred.mean() + d_gt.mean()), cap))
    for t in thresholds:
        p, r = float((d_pred < t).mean()), float((d_gt < t).mean())
        out[f"f_{t:.2f}"] = 2 * p * r / (p + r) if p + r > 0 else 0.0
    return out
