"""The recognition benchmark's scoring: the settings of a scene's cameras, the 80 ground-truth cameras, the
predictions rendered from Gaussians or meshes, a scene's metrics (`score`), and the ruler meshes (bbox cylinders,
the two-view visual hull) that the pseudo-presets score like any method."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from recon.metrics import (
    SURFACE_THRESHOLDS,
    THRESHOLDS,
    depth_accuracy,
    instance_ious,
    match_instances,
    surface_samples,
    surface_scores,
)

SHIFT_M = np.array([0.10, 0.0, 0.0])
HULL_STEP_M = 0.004  # the visual_hull row's carving grid
PRED_SEED = 1000  # predicted surfaces are sampled with other seeds than the true ones (an oracle is not exact)
METRIC_KEYS = [f"scene_rel_{t:.2f}" for t in THRESHOLDS] + [f"inst_rel_{t:.2f}" for t in THRESHOLDS] + ["iou"]
ABS_THRESHOLDS = (0.01, 0.02, 0.05, 0.10, 0.20)  # metres
ABS_KEYS = [f"scene_abs_{t:.2f}m" for t in ABS_THRESHOLDS] + [f"inst_abs_{t:.2f}m" for t in ABS_THRESHOLDS]
SURFACE_KEYS = ["chamfer_mm"] + [f"f_{t:.2f}" for t in SURFACE_THRESHOLDS]  # per instance, means over instances


@dataclass
class BenchSettings:
    image_size: int = 128  # novel-view render size
    input_size: int = 256  # the env's front views
    fov_deg: float = 36.0  # fits the shelf's inner box from 1.5 m
    radius: float = 1.5
    elevations_deg: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0)
    azimuths: int = 20
    split: str = "easy"  # "easy" (the test objects, upright, plain colours), "hard" (dreamgrasp_env.envs.hard) or "all"
    obs_mode: str = "rgb+masks"  # "rgb": no simulator masks; instances segmented from the two images (issue 15)
    seed0: int = 0  # scenes are seeds seed0 .. seed0 + scenes - 1 (keep the seeds you tune on apart from these)

    @property
    def scene_splits(self) -> tuple[str, ...]:
        """The splits whose scenes this run scores, each for every object count and seed."""
        return ("easy", "hard") if self.split == "all" else ("easy" if self.split == "test" else self.split,)


def bench_cameras(centre: np.ndarray, s: BenchSettings):
    """The 80 ground-truth cameras (CameraConfig), all looking at the workspace centre."""
    from dreamgrasp_env.sim.camera import CameraConfig

    cams = []
    for e in s.elevations_deg:
        for k in range(s.azimuths):
            a = 2 * math.pi * k / s.azimuths
            er = math.radians(e)
            eye = centre + s.radius * np.array([math.cos(er) * math.cos(a), math.cos(er) * math.sin(a), math.sin(er)])
            cams.append(
                CameraConfig(
                    f"bench_e{e:.0f}_a{k}",
                    eye=tuple(eye),
                    target=tuple(centre),
                    fov_deg=s.fov_deg,
                    width=s.image_size,
                    height=s.image_size,
                    up=(0.0, 0.0, 1.0),
                )
            )
    return cams


def gaussian_predictions(result, cams) -> tuple[np.ndarray, dict[int, np.ndarray], np.ndarray]:
    """Scene depth [V,H,W], per-instance depth alone, instance-id images, rendered from the Gaussians."""
    import torch

    from recon.render import render_instance_masks, render_model

    Ks = torch.tensor(np.stack([c.intrinsic_cv for c in cams]), dtype=torch.float32)
    V = torch.tensor(np.stack([c.extrinsic_cv for c in cams]), dtype=torch.float32)
    W, H = cams[0].width, cams[0].height
    thr = result.config.export.alpha_threshold

    def depth_of(model):
        if len(model) == 0:
            return np.zeros((len(cams), H, W), np.float32)
        with torch.no_grad():
            out = render_model(model, V, Ks, W, H, result.config.backend, features=False)
        return torch.where(out.alpha > thr, out.depth, torch.zeros_like(out.depth)).numpy()

    scene_model = result.model.subset(result.model.opacities.detach() > result.config.segmentation.min_opacity)
    scene = depth_of(scene_model)
    per = {inst.id: depth_of(inst.gaussians) for inst in result.instances}
    ids = render_instance_masks(result.instances, Ks, V, W, H, result.config.backend, thr).numpy()
    return scene, per, ids


def mesh_predictions(meshes: dict, cams) -> tuple[np.ndarray, dict[int, np.ndarray], np.ndarray]:
    from dreamgrasp_env.envs.ground_truth import render_meshes

    together = render_meshes(meshes, cams)
    per = {i: render_meshes({i: m}, cams).depth for i, m in meshes.items()}
    return together.depth, per, together.masks


def score(
    pred_scene,
    pred_inst,
    pred_ids,
    gt_scene,
    gt_inst,
    gt_ids,
    pred_meshes: dict | None = None,
    gt_samples: dict[int, np.ndarray] | None = None,
) -> dict[str, float]:
    """All metrics of one scene: predicted instances matched to ground truth by IoU.

    With `pred_meshes` (id -> mesh, the ids of `pred_ids`) and `gt_samples` (true id -> surface points) the
    surface metrics too: per true instance, Chamfer-L1 in mm and F-scores against its matched prediction.
    """
    mapping = match_instances(pred_ids, gt_ids)
    row: dict[str, float] = {}
    empty = np.zeros_like(gt_scene)
    for t in sorted(set(THRESHOLDS) | set(ABS_THRESHOLDS)):
        rel, ab = [], []
        for g, gt_d in gt_inst.items():
            p = pred_inst.get(mapping.get(g), empty)
            if t in THRESHOLDS:
                rel.append(depth_accuracy(p, gt_d, t, relative=True))
            ab.append(depth_accuracy(p, gt_d, t, relative=False))
        if t in THRESHOLDS:
            row[f"scene_rel_{t:.2f}"] = depth_accuracy(pred_scene, gt_scene, t, relative=True)
            row[f"inst_rel_{t:.2f}"] = float(np.nanmean(rel)) if rel else float("nan")
        row[f"scene_abs_{t:.2f}m"] = depth_accuracy(pred_scene, gt_scene, t, relative=False)
        row[f"inst_abs_{t:.2f}m"] = float(np.nanmean(ab)) if ab else float("nan")
    ious = instance_ious(pred_ids, gt_ids, mapping)
    row["iou"] = float(np.nanmean(list(ious.values()))) if ious else float("nan")
    if pred_meshes is not None and gt_samples:
        per = []
        for g, gt_pts in gt_samples.items():
            p = mapping.get(g)
            mesh = pred_meshes.get(p) if p is not None else None
            per.append(surface_scores(surface_samples(mesh, seed=PRED_SEED + g), gt_pts))
        row["chamfer_mm"] = 1e3 * float(np.mean([s["chamfer"] for s in per]))
        for t in SURFACE_THRESHOLDS:
            row[f"f_{t:.2f}"] = float(np.mean([s[f"f_{t:.2f}"] for s in per]))
    return row


def bbox_cylinders(meshes: dict) -> dict:
    """An upright elliptic cylinder filling each mesh's axis-aligned bounding box (the cylinder ruler)."""
    import trimesh

    out = {}
    for i, m in meshes.items():
        lo, hi = m.bounds
        cyl = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=64)
        cyl.apply_scale([(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, hi[2] - lo[2]])
        cyl.apply_translation(0.5 * (lo + hi))
        out[i] = cyl
    return out


def visual_hull_meshes(given, step: float = HULL_STEP_M) -> dict:
    """Per instance of the input masks, the two-view carved hull (occlusion allowed) as a marching-cubes mesh."""
    import trimesh
    from skimage.measure import marching_cubes

    from agents.perception.views import carved_points

    lo = np.asarray(given.workspace[0], dtype=float)
    out = {}
    for i in given.labels:
        pts = carved_points(given, i, step)
        if len(pts) == 0:
            continue
        idx = np.round((pts - lo - step / 2) / step).astype(int)
        base = idx.min(0) - 1
        grid = np.zeros(idx.max(0) - base + 2, dtype=np.float32)  # a one-cell empty ring around the hull
        grid[tuple((idx - base).T)] = 1.0
        verts, faces, _, _ = marching_cubes(grid, 0.5)
        out[i] = trimesh.Trimesh((verts + base) * step + lo + step / 2, faces, process=True)
    return out
