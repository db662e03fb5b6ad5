"""The paper's recognition benchmark (Section 5.1, Appendix E) on the env's scenes.

Per scene: the env's two front views (ground-truth masks and labels as input, as the paper does
in simulation) go through a recon preset; ground truth and prediction are rendered from 80
cameras on a 1.5 m sphere around the workspace centre (elevation 0-60 degrees in 4 steps x 20
azimuths, objects only), and compared: scene depth accuracy, instance depth accuracy (each
instance alone), instance mask IoU (bipartite matching on IoU). Predictions are rendered both
from the Gaussians (`source=gaussians`) and from the TSDF meshes (`source=mesh`, through the
same renderer as the ground truth).

Tight metrics beside the paper's (whose relative delta 0.05 at 1.5 m lets a pixel be 7.5 cm off, more
than an object's radius): absolute depth accuracy at 1, 2 and 5 cm, and per ground-truth instance the
Chamfer-L1 (mm) and F-score at 1 and 2 cm between surface samples of the predicted and the true mesh
(`source=mesh` only; an unmatched or lost instance scores F 0 and the capped Chamfer distance,
recon.metrics.CHAMFER_CAP_M). A scene that failed counts as 0 (and the capped distance) in every mean.

Ruler rows, computed like any preset (pseudo-presets): `oracle` (ground-truth meshes through the mesh
path: 1.0 up to rendering and sampling noise), `oracle_shifted` (the same meshes moved 10 cm: must
score low), `oracle_bbox_cylinders` (an upright elliptic cylinder filling each true bounding box: the
score a method must clearly beat) and `visual_hull` (the two-view carving of each instance from the
input masks alone, occlusion allowed, no learning: agents.perception.views.carved_points at 4 mm).
"""

from __future__ import annotations

import csv
import json
import math
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from agents import interrupt
from recon.metrics import (
    CHAMFER_CAP_M,
    SURFACE_THRESHOLDS,
    THRESHOLDS,
    depth_accuracy,
    instance_ious,
    match_instances,
    surface_samples,
    surface_scores,
)

PSEUDO_PRESETS = ("oracle", "oracle_shifted", "oracle_bbox_cylinders", "visual_hull")
SHIFT_M = np.array([0.10, 0.0, 0.0])
HULL_STEP_M = 0.004  # the visual_hull row's carving grid
PRED_SEED = 1000  # predicted surfaces are sampled with other seeds than the true ones (an oracle is not exact)
PAPER_ROWS = {  # Table 1 of the paper: scene d0.05/0.10/0.20, instance d0.05/0.10/0.20, mask IoU
    "CGC (paper)": (0.527, 0.575, 0.586, 0.467, 0.493, 0.495, 0.482),
    "Zero123* (paper)": (0.747, 0.789, 0.793, 0.666, 0.694, 0.695, 0.705),
    "DreamGrasp (paper)": (0.780, 0.827, 0.831, 0.749, 0.780, 0.781, 0.759),
}
METRIC_KEYS = [f"scene_rel_{t:.2f}" for t in THRESHOLDS] + [f"inst_rel_{t:.2f}" for t in THRESHOLDS] + ["iou"]
ABS_THRESHOLDS = (0.01, 0.02, 0.05, 0.10, 0.20)  # metres
ABS_KEYS = [f"scene_abs_{t:.2f}m" for t in ABS_THRESHOLDS] + [f"inst_abs_{t:.2f}m" for t in ABS_THRESHOLDS]
SURFACE_KEYS = ["chamfer_mm"] + [f"f_{t:.2f}" for t in SURFACE_THRESHOLDS]  # per instance, means over instances
ROW_FIELDS = [
    "preset",
    "source",
    "split",
    "objects",
    "seed",
    *METRIC_KEYS,
    *ABS_KEYS,
    *SURFACE_KEYS,
    "instances",
    "lost",
    "recon_s",
    "scene_s",
    "error",
]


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


OBS_MODES = ("rgb+masks", "rgb")
BENCH_SPLITS = ("easy", "hard", "all", "train")  # "all": the easy and the hard scenes; "test" is read as "easy"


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


def run_scene(
    preset: str, objects: int, seed: int, s: BenchSettings, pictures: Path | None = None, split: str | None = None
) -> list[dict]:
    """Rows (one per prediction source) for one scene of `split` (the settings' first); a failure is a row with its
    error."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401

    t0 = time.perf_counter()
    split = split or s.scene_splits[0]
    base = {"preset": preset, "split": split, "objects": objects, "seed": seed}
    env = gym.make(
        "DreamGrasp/ShelfDeclutter-v1",
        num_objects=objects,
        image_size=s.input_size,
        object_split="test" if split == "easy" else split,
        obs_mode=s.obs_mode,
    )
    try:
        obs, info = env.reset(seed=seed)
        gt = env.unwrapped.ground_truth()
    finally:
        env.close()
    lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)
    cams = bench_cameras(0.5 * (lower + upper), s)
    gt_all = gt.render(cams)
    gt_inst = {i: gt.render(cams, [i]).depth for i in gt.instances}
    gt_samples = {i: surface_samples(m, seed=i) for i, m in gt.meshes().items()}
    rows = []
    try:
        from agents.perception import recon_input

        recon_s = 0.0
        meshes_of: dict[str, dict | None] = {}
        if preset in PSEUDO_PRESETS:
            t = time.perf_counter()
            meshes = gt.meshes()
            if preset == "oracle_shifted":
                for m in meshes.values():
                    m.apply_translation(SHIFT_M)
            elif preset == "oracle_bbox_cylinders":
                meshes = bbox_cylinders(meshes)
            elif preset == "visual_hull":
                given = recon_input(obs, info)
                meshes = {given.source_id(i): m for i, m in visual_hull_meshes(given).items()}
            recon_s = time.perf_counter() - t
            sources = {"mesh": mesh_predictions(meshes, cams)}
            meshes_of["mesh"] = meshes
            n_inst, lost = len(meshes), 0
        else:
            from recon import reconstruct

            given = recon_input(obs, info)
            t = time.perf_counter()
            result = reconstruct(given.views, given.labels, given.workspace, preset, progress=False)
            recon_s = time.perf_counter() - t
            # Named as the observation names them (the env's ids with masks): pictures colour each object as the
            # ground truth does. Scoring matches instances by overlap, so it does not depend on names.
            result.instances = [replace(i, id=given.source_id(i.id)) for i in result.instances]
            kept = {i.id: i.mesh for i in result.instances if not i.lost}
            sources = {"gaussians": gaussian_predictions(result, cams), "mesh": mesh_predictions(kept, cams)}
            meshes_of["mesh"] = kept
            n_inst, lost = len(kept), sum(i.lost for i in result.instances)
        for source, (p_scene, p_inst, p_ids) in sources.items():
            scored = score(
                p_scene, p_inst, p_ids, gt_all.depth, gt_inst, gt_all.masks, meshes_of.get(source), gt_samples
            )
            row = {**base, "source": source, **scored}
            row.update(instances=n_inst, lost=lost, recon_s=round(recon_s, 2), error="" if n_inst else "no instance")
            rows.append(row)
        if pictures is not None:
            save_scene_pictures(pictures, preset, objects, seed, cams, gt_all, sources, split)
            from recon.report import write_comparison_glb  # the report's 3D view: true and predicted meshes

            write_comparison_glb(
                pictures / f"{picture_stem(preset, split, objects, seed)}.glb",
                {i: (t.label, t.mesh) for i, t in gt.instances.items()},
                meshes_of.get("mesh") or {},
            )
    except Exception as err:  # recorded, and the benchmark goes on
        rows.append(
            {**base, "source": "-", "error": f"{type(err).__name__}: {err}", "traceback": traceback.format_exc(limit=3)}
        )
    for row in rows:
        row["scene_s"] = round(time.perf_counter() - t0, 2)
    return rows


def picture_stem(preset: str, split: str, objects: int, seed: int) -> str:
    """File name (no suffix) of a scene's pictures: the easy split keeps the names from before the splits."""
    return f"{preset}_{'' if split == 'easy' else split + '_'}{objects}obj_seed{seed}"


def save_scene_pictures(
    folder: Path, preset: str, objects: int, seed: int, cams, gt, sources, split: str = "easy"
) -> None:
    """Ground-truth vs predicted depth from four views with the error drawn, and the instance masks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recon.figures import colourise

    folder.mkdir(parents=True, exist_ok=True)
    # Elevation 20 degrees, four azimuths (with the default 4 x 20 cameras); spread over fewer cameras otherwise.
    picks = (
        [20 + k for k in (0, 5, 10, 15)]
        if len(cams) >= 40
        else sorted({int(k) for k in np.linspace(0, len(cams) - 1, min(4, len(cams)))})
    )
    n_src = len(sources)
    fig, axes = plt.subplots(len(picks), 2 + 3 * n_src, figsize=(2.0 * (2 + 3 * n_src), 2.0 * len(picks)))
    vmax = float(gt.depth[gt.depth > 0].max()) if (gt.depth > 0).any() else 2.0
    vmin = float(gt.depth[gt.depth > 0].min()) if (gt.depth > 0).any() else 1.0
    for r, v in enumerate(picks):
        cols = [("GT depth", gt.depth[v], "depth"), ("GT masks", colourise(gt.masks[v]), None)]
        for name, (p_scene, _, p_ids) in sources.items():
            err = np.where((gt.depth[v] > 0) | (p_scene[v] > 0), np.abs(p_scene[v] - gt.depth[v]), np.nan)
            cols += [
                (f"{name} depth", p_scene[v], "depth"),
                (f"{name} |error| m", err, "err"),
                (f"{name} masks", colourise(p_ids[v]), None),
            ]
        for c, (title, img, kind) in enumerate(cols):
            ax = axes[r, c]
            if kind == "depth":
                ax.imshow(np.where(img > 0, img, np.nan), vmin=vmin, vmax=vmax, cmap="viridis")
            elif kind == "err":
                ax.imshow(np.minimum(img, 0.2), vmin=0, vmax=0.2, cmap="magma")
            else:
                ax.imshow(img)
            ax.set_axis_off()
            if r == 0:
                ax.set_title(title, fontsize=7)
    fig.suptitle(f"{preset}, {split} split, {objects} objects, seed {seed} (error clipped at 0.2 m)", fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / f"{picture_stem(preset, split, objects, seed)}.png", dpi=110)
    plt.close(fig)


def scored_rows(rows: list[dict]) -> list[dict]:
    """The rows the means are taken over: each failed scene stands in as a row per source that scores 0 (F, depth
    accuracy, IoU) and the capped Chamfer distance, so a failure lowers the means instead of leaving them."""
    ok = [r for r in rows if r.get("source") not in ("-", None, "")]
    sources: dict[str, set[str]] = {}
    have: set[tuple] = set()
    for r in ok:
        sources.setdefault(r["preset"], set()).add(r["source"])
        have.add((r["preset"], r["source"], _split(r), int(r["objects"]), int(r["seed"])))
    zeros = dict.fromkeys(METRIC_KEYS + ABS_KEYS + SURFACE_KEYS[1:], 0.0) | {"chamfer_mm": 1e3 * CHAMFER_CAP_M}
    out = list(ok)
    for r in rows:
        if r.get("source") not in ("-", None, ""):
            continue
        for src in sorted(sources.get(r["preset"], {"mesh"})):
            if (r["preset"], src, _split(r), int(r["objects"]), int(r["seed"])) not in have:
                out.append({**r, **zeros, "source": src, "failed": True})
    return out


def _split(row: dict) -> str:
    """A row's scene split (rows from before the splits are easy scenes)."""
    return row.get("split") or "easy"


def _mean(rs: list[dict], key: str) -> float:
    vals = [float(r[key]) for r in rs if r.get(key) not in (None, "")]
    return float(np.nanmean(vals)) if vals else float("nan")


def summarize(rows: list[dict]) -> tuple[str, dict]:
    """Table 1 layout (means over scenes), the tight metrics and the per-object-count tables, as Markdown and a dict.

    A failed scene counts as 0 in every mean (see scored_rows); `failed` says how many there were.
    """
    groups: dict[tuple, list[dict]] = {}
    several = len({_split(r) for r in rows}) > 1  # then a method's row per split: "preset [hard]"
    for r in scored_rows(rows):
        name = f"{r['preset']} [{_split(r)}]" if several else r["preset"]
        groups.setdefault((name, r["source"]), []).append(r)
    head = "| method | source | scenes | failed | scene d0.05 | d0.10 | d0.20 | inst d0.05 | d0.10 | d0.20 | mask IoU |"
    lines = [
        "Depth accuracy (relative threshold |d - d_gt| / d_gt < delta), mask IoU; means over scenes "
        "(a failed scene counts as 0).",
        "",
        head,
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    table = {}
    for (preset, source), rs in sorted(groups.items()):
        means = [_mean(rs, k) for k in METRIC_KEYS]
        failed = sum(bool(r.get("failed")) for r in rs)
        table[f"{preset}/{source}"] = dict(zip(METRIC_KEYS, means, strict=True)) | {"scenes": len(rs), "failed": failed}
        lines.append(f"| {preset} | {source} | {len(rs)} | {failed} | " + " | ".join(f"{m:.3f}" for m in means) + " |")
    for name, vals in PAPER_ROWS.items():
        lines.append(f"| {name} | - | 80 | - | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    cap_mm = 1e3 * CHAMFER_CAP_M
    lines += [
        "",
        "Tight metrics: per true instance Chamfer-L1 (mm) and F-score at 1 / 2 cm between surface samples of "
        f"the predicted and true meshes (unmatched or lost: F 0, {cap_mm:.0f} mm), and absolute depth accuracy "
        "(|d - d_gt| < delta metres):",
        "",
        "| method | source | scenes | inst Chamfer-L1 mm | inst F@1cm | inst F@2cm | scene 1 cm | 2 cm | 5 cm "
        "| inst 1 cm | 2 cm | 5 cm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    tight_abs = [f"{w}_abs_{t:.2f}m" for w in ("scene", "inst") for t in (0.01, 0.02, 0.05)]
    for (preset, source), rs in sorted(groups.items()):
        surf = [_mean(rs, k) for k in SURFACE_KEYS]
        ab = [_mean(rs, k) for k in tight_abs]
        table[f"{preset}/{source}"].update(dict(zip(SURFACE_KEYS, surf, strict=True)))
        cells = [f"{surf[0]:.1f}", f"{surf[1]:.3f}", f"{surf[2]:.3f}"] if source == "mesh" else ["-"] * 3
        lines.append(f"| {preset} | {source} | {len(rs)} | " + " | ".join(cells + [f"{m:.3f}" for m in ab]) + " |")
    lines += [
        "",
        "Absolute thresholds, wide (|d - d_gt| < delta metres):",
        "",
        "| method | source | scene 10 cm | 20 cm | inst 10 cm | 20 cm |",
        "|---|---|---|---|---|---|",
    ]
    wide_abs = [f"{w}_abs_{t:.2f}m" for w in ("scene", "inst") for t in (0.10, 0.20)]
    for (preset, source), rs in sorted(groups.items()):
        table[f"{preset}/{source}"].update({k: _mean(rs, k) for k in ABS_KEYS})
        lines.append(f"| {preset} | {source} | " + " | ".join(f"{_mean(rs, k):.3f}" for k in wide_abs) + " |")
    lines += [
        "",
        "Per object count (Appendix E layout, with the tight instance metrics):",
        "",
        "| method | source | objects | scene d0.05 | d0.10 | d0.20 | inst d0.05 | d0.10 | d0.20 | mask IoU "
        "| Chamfer mm | F@1cm | F@2cm | s/scene |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (preset, source), rs in sorted(groups.items()):
        for n in sorted({int(r["objects"]) for r in rs}):
            sub = [r for r in rs if int(r["objects"]) == n]
            means = [_mean(sub, k) for k in METRIC_KEYS]
            surf = [f"{_mean(sub, k):.3f}" for k in SURFACE_KEYS] if source == "mesh" else ["-"] * 3
            if source == "mesh":
                surf[0] = f"{_mean(sub, 'chamfer_mm'):.1f}"
            secs = _mean(sub, "scene_s")
            lines.append(
                f"| {preset} | {source} | {n} | "
                + " | ".join(f"{m:.3f}" for m in means)
                + " | "
                + " | ".join(surf)
                + f" | {secs:.1f} |"
            )
    failed = [r for r in rows if r.get("source") in ("-", None, "")]
    if failed:
        lines += [
            "",
            f"{len(failed)} scene(s) failed (counted as 0): "
            + "; ".join(f"{_split(r)} {r['objects']}/{r['seed']}: {r['error']}" for r in failed[:5]),
        ]
    return "\n".join(lines), table


def write_rows(path: Path, rows: list[dict]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, ROW_FIELDS, extrasaction="ignore")
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in ROW_FIELDS})


def drop_torn_line(path: Path) -> None:
    """Cut a last line a killed run left half-written (rows are appended whole, so only it can be torn); its
    scene runs again."""
    if not path.exists():
        return
    text = path.read_text()
    if text and not text.endswith("\n"):
        from agents.evaluation.evaluate import atomic_write_text

        print(f"{path}: dropped a torn last line; that scene runs again", flush=True)
        atomic_write_text(path, text[: text.rfind("\n") + 1])


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def run_bench(
    preset: str,
    object_counts: list[int],
    scenes: int,
    out: Path,
    settings: BenchSettings,
    pictures_per_count: int = 1,
    overwrite: bool = False,
    progress: bool = True,
) -> str:
    """Run (or resume) the benchmark into `out`: scenes.csv, summary.md/json, pictures/. The folder is locked
    while the run writes it; config.json records the settings, the versions and the source commit."""
    from agents.evaluation.results import RunLock
    from recon.config import available_presets

    if scenes < 1:
        raise ValueError("--scenes must be at least 1")
    if settings.seed0 < 0:
        raise ValueError(f"--seed0 must be >= 0, got {settings.seed0}")
    if settings.obs_mode not in OBS_MODES:
        raise ValueError(f"unknown obs_mode {settings.obs_mode!r}; known: {', '.join(OBS_MODES)}")
    if preset not in PSEUDO_PRESETS and preset not in available_presets() and not Path(preset).is_file():
        raise ValueError(
            f"unknown preset {preset!r}; available: {', '.join(available_presets() + list(PSEUDO_PRESETS))}"
        )
    out.mkdir(parents=True, exist_ok=True)
    if settings.split not in (*BENCH_SPLITS, "test"):
        raise ValueError(f"unknown split {settings.split!r}; known: {', '.join(BENCH_SPLITS)}")
    config = {"preset": preset, "settings": settings.__dict__, "kind": "recon-bench"}
    cfg_path = out / "config.json"
    if cfg_path.exists() and not overwrite:
        try:
            old = json.loads(cfg_path.read_text())
        except json.JSONDecodeError:
            raise ValueError(f"{cfg_path} is not JSON; use another folder or --overwrite") from None
        old_settings = {"obs_mode": "rgb+masks", "seed0": 0, **old.get("settings", {})}  # older folders
        old_settings["split"] = "easy" if old_settings.get("split") == "test" else old_settings.get("split")
        if old.get("kind") != "recon-bench" or old_settings != json.loads(json.dumps(settings.__dict__)):
            raise ValueError(f"{out} holds results of another run ({cfg_path}); use another folder or --overwrite")
    with RunLock(out):  # a second run into this folder stops here, before it writes or deletes anything
        if overwrite and (out / "scenes.csv").exists():
            (out / "scenes.csv").unlink()
        if (out / "scenes.csv").exists():
            with (out / "scenes.csv").open() as f:
                if f.readline().strip().split(",") != ROW_FIELDS:
                    raise ValueError(
                        f"{out / 'scenes.csv'} has other columns (an older recon-bench); use another "
                        "folder or --overwrite"
                    )
        return _run_locked(preset, object_counts, scenes, out, settings, config, pictures_per_count, progress)


def _run_locked(
    preset: str,
    object_counts: list[int],
    scenes: int,
    out: Path,
    settings: BenchSettings,
    config: dict,
    pictures_per_count: int,
    progress: bool,
) -> str:
    from tqdm import tqdm

    from agents.evaluation.evaluate import atomic_write_text, versions

    atomic_write_text(out / "config.json", json.dumps({**config, "versions": versions()}, indent=1))
    drop_torn_line(out / "scenes.csv")
    rows = read_rows(out / "scenes.csv")
    done = {(r["preset"], _split(r), int(r["objects"]), int(r["seed"])) for r in rows}
    # Seed-major order: an interrupted run still covers every object count (and split) evenly, and resumes.
    seeds = range(settings.seed0, settings.seed0 + scenes)
    todo = [
        (sp, n, s)
        for s in seeds
        for sp in settings.scene_splits
        for n in object_counts
        if (preset, sp, n, s) not in done
    ]
    try:
        for sp, n, s in tqdm(todo, desc=f"recon-bench {preset}", disable=not progress):
            pics = out / "pictures" if s < settings.seed0 + pictures_per_count else None
            new = run_scene(preset, n, s, settings, pics, sp)
            with interrupt.deferred():  # a scene's rows (one per source) are written together or not at all
                write_rows(out / "scenes.csv", new)
            rows += new
    except interrupt.Interrupted as stop:  # the scenes written so far stay; the same command runs the rest
        wanted = {(preset, sp, n, s) for s in seeds for sp in settings.scene_splits for n in object_counts}
        got = {(r["preset"], _split(r), int(r["objects"]), int(r["seed"])) for r in read_rows(out / "scenes.csv")}
        stop.progress = f"{len(got & wanted)} of {len(wanted)} scenes done; run the same command to resume"
        raise
    table, data = summarize(read_rows(out / "scenes.csv"))
    table += pictures_section(out)
    data["obs_mode"] = settings.obs_mode
    if settings.obs_mode == "rgb":
        table += (
            "\n\n*Input: the two RGB images alone (obs_mode rgb): instance masks, cross-view ids and labels "
            "from the shelf segmenter, not the simulator.*"
        )
    atomic_write_text(out / "summary.md", table + "\n")
    atomic_write_text(out / "summary.json", json.dumps(data, indent=1))
    return table


def pictures_section(out: Path) -> str:
    """Markdown links to the scene pictures (ground truth, prediction and per-pixel error side by side)."""
    pngs = sorted((out / "pictures").glob("*.png")) if (out / "pictures").is_dir() else []
    if not pngs:
        return ""
    lines = ["", "", "Pictures (ground truth, prediction and per-pixel |error|, 4 of the 80 views):", ""]
    lines += [f"![{p.stem}](pictures/{p.name})" for p in pngs]
    return "\n".join(lines)


def _run_label(folder: Path, rows: list[dict]) -> str:
    """A run's method name: its preset, with "(rgb)" when it scored the two images alone."""
    preset = next((r["preset"] for r in rows if r.get("preset")), folder.name)
    try:
        mode = json.loads((folder / "config.json").read_text()).get("settings", {}).get("obs_mode", "rgb+masks")
    except (OSError, ValueError):
        mode = "rgb+masks"
    return f"{preset} (rgb)" if mode == "rgb" else preset


def compare_runs(folders: list[Path], common: bool = True) -> tuple[str, dict]:
    """Side by side: the rows of several recon-bench folders, restricted to the scenes every run has.

    Runs stop and resume, so their scene sets differ; comparing means over different scenes
    mixes the method's effect with the scenes'. With `common`, only the (objects, seed) pairs
    that every run scored are kept, and the table says how many.
    """
    if len(folders) < 1:
        raise ValueError("name at least one recon-bench folder")
    runs, labels = [], []
    for folder in folders:
        rows = read_rows(Path(folder) / "scenes.csv")  # failed scenes too: they count as 0
        if not any(r.get("source") not in ("-", None, "") for r in rows):
            raise ValueError(f"{folder} has no scored scenes (no scenes.csv rows); is it a recon-bench folder?")
        runs.append(rows)
        labels.append(_run_label(Path(folder), rows))
    for i, rows in enumerate(runs):  # a row per run: the same preset twice (masks and RGB, two versions) stays apart
        label = labels[i] if labels.count(labels[i]) == 1 else f"{labels[i]} [{Path(folders[i]).name}]"
        for r in rows:
            r["preset"] = label
    keys = [{(_split(r), int(r["objects"]), int(r["seed"])) for r in rows} for rows in runs]
    shared = set.intersection(*keys) if common else set.union(*keys)
    if not shared:
        raise ValueError("the runs share no scene; run them on the same --objects and --scenes, or pass --all")
    rows = [r for rs in runs for r in rs if (_split(r), int(r["objects"]), int(r["seed"])) in shared]
    table, data = summarize(rows)
    counts = sorted({n for _, n, _ in shared})
    what = "scenes common to all runs" if common else "all scenes of each run"
    head = f"{len(shared)} {what} (object counts {', '.join(map(str, counts))}) from: " + ", ".join(map(str, folders))
    return head + "\n\n" + table, data | {"scenes": sorted(shared)}
