"""The paper's recognition benchmark (Section 5.1, Appendix E) on the env's scenes.

Per scene: the env's two front views (ground-truth masks and labels as input, as the paper does
in simulation) go through a recon preset; ground truth and prediction are rendered from 80
cameras on a 1.5 m sphere around the workspace centre (elevation 0-60 degrees in 4 steps x 20
azimuths, objects only), and compared: scene depth accuracy, instance depth accuracy (each
instance alone), instance mask IoU (bipartite matching on IoU). Predictions are rendered both
from the Gaussians (`source=gaussians`) and from the TSDF meshes (`source=mesh`, through the
same renderer as the ground truth).

Pseudo-presets test the ruler: `oracle` (ground-truth meshes through the mesh path: 1.0 up to
rendering noise) and `oracle_shifted` (the same meshes moved 10 cm: must score low).
"""

from __future__ import annotations

import csv
import json
import math
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from recon.metrics import THRESHOLDS, depth_accuracy, instance_ious, match_instances

PSEUDO_PRESETS = ("oracle", "oracle_shifted")
SHIFT_M = np.array([0.10, 0.0, 0.0])
PAPER_ROWS = {  # Table 1 of the paper: scene d0.05/0.10/0.20, instance d0.05/0.10/0.20, mask IoU
    "CGC (paper)": (0.527, 0.575, 0.586, 0.467, 0.493, 0.495, 0.482),
    "Zero123* (paper)": (0.747, 0.789, 0.793, 0.666, 0.694, 0.695, 0.705),
    "DreamGrasp (paper)": (0.780, 0.827, 0.831, 0.749, 0.780, 0.781, 0.759),
}
METRIC_KEYS = [f"scene_rel_{t:.2f}" for t in THRESHOLDS] + [f"inst_rel_{t:.2f}" for t in THRESHOLDS] + ["iou"]
ABS_KEYS = [f"scene_abs_{t:.2f}m" for t in THRESHOLDS] + [f"inst_abs_{t:.2f}m" for t in THRESHOLDS]
ROW_FIELDS = ["preset", "source", "objects", "seed", *METRIC_KEYS, *ABS_KEYS, "instances", "lost", "recon_s",
              "scene_s", "error"]  # fmt: skip


@dataclass
class BenchSettings:
    image_size: int = 128  # novel-view render size
    input_size: int = 256  # the env's front views
    fov_deg: float = 36.0  # fits the shelf's inner box from 1.5 m
    radius: float = 1.5
    elevations_deg: tuple[float, ...] = (0.0, 20.0, 40.0, 60.0)
    azimuths: int = 20
    split: str = "test"


def bench_cameras(centre: np.ndarray, s: BenchSettings):
    """The 80 ground-truth cameras (CameraConfig), all looking at the workspace centre."""
    from dreamgrasp_env.sim.camera import CameraConfig

    cams = []
    for e in s.elevations_deg:
        for k in range(s.azimuths):
            a = 2 * math.pi * k / s.azimuths
            er = math.radians(e)
            eye = centre + s.radius * np.array([math.cos(er) * math.cos(a), math.cos(er) * math.sin(a), math.sin(er)])
            cams.append(CameraConfig(f"bench_e{e:.0f}_a{k}", eye=tuple(eye), target=tuple(centre), fov_deg=s.fov_deg,
                                     width=s.image_size, height=s.image_size, up=(0.0, 0.0, 1.0)))  # fmt: skip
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


def score(pred_scene, pred_inst, pred_ids, gt_scene, gt_inst, gt_ids) -> dict[str, float]:
    """All metrics of one scene: predicted instances matched to ground truth by IoU."""
    mapping = match_instances(pred_ids, gt_ids)
    row: dict[str, float] = {}
    empty = np.zeros_like(gt_scene)
    for t in THRESHOLDS:
        row[f"scene_rel_{t:.2f}"] = depth_accuracy(pred_scene, gt_scene, t, relative=True)
        row[f"scene_abs_{t:.2f}m"] = depth_accuracy(pred_scene, gt_scene, t, relative=False)
        rel, ab = [], []
        for g, gt_d in gt_inst.items():
            p = pred_inst.get(mapping.get(g), empty)
            rel.append(depth_accuracy(p, gt_d, t, relative=True))
            ab.append(depth_accuracy(p, gt_d, t, relative=False))
        row[f"inst_rel_{t:.2f}"] = float(np.nanmean(rel)) if rel else float("nan")
        row[f"inst_abs_{t:.2f}m"] = float(np.nanmean(ab)) if ab else float("nan")
    ious = instance_ious(pred_ids, gt_ids, mapping)
    row["iou"] = float(np.nanmean(list(ious.values()))) if ious else float("nan")
    return row


def run_scene(preset: str, objects: int, seed: int, s: BenchSettings, pictures: Path | None = None) -> list[dict]:
    """Rows (one per prediction source) for one scene; a failure is a row with its error."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401

    t0 = time.perf_counter()
    base = {"preset": preset, "objects": objects, "seed": seed}
    env = gym.make("DreamGrasp/ShelfDeclutter-v0", num_objects=objects, image_size=s.input_size,
                   object_split=s.split)  # fmt: skip
    try:
        obs, info = env.reset(seed=seed)
        gt = env.unwrapped.ground_truth()
    finally:
        env.close()
    lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)
    cams = bench_cameras(0.5 * (lower + upper), s)
    gt_all = gt.render(cams)
    gt_inst = {i: gt.render(cams, [i]).depth for i in gt.instances}
    rows = []
    try:
        recon_s = 0.0
        if preset in PSEUDO_PRESETS:
            meshes = gt.meshes()
            if preset == "oracle_shifted":
                for m in meshes.values():
                    m.apply_translation(SHIFT_M)
            sources = {"mesh": mesh_predictions(meshes, cams)}
            n_inst, lost = len(meshes), 0
        else:
            from agents.perception import recon_input
            from recon import reconstruct

            given = recon_input(obs, info)
            t = time.perf_counter()
            result = reconstruct(given.views, given.labels, given.workspace, preset, progress=False)
            recon_s = time.perf_counter() - t
            kept = {i.id: i.mesh for i in result.instances if not i.lost}
            sources = {"gaussians": gaussian_predictions(result, cams), "mesh": mesh_predictions(kept, cams)}
            n_inst, lost = len(kept), sum(i.lost for i in result.instances)
        for source, (p_scene, p_inst, p_ids) in sources.items():
            row = {**base, "source": source, **score(p_scene, p_inst, p_ids, gt_all.depth, gt_inst, gt_all.masks)}
            row.update(instances=n_inst, lost=lost, recon_s=round(recon_s, 2), error="" if n_inst else "no instance")
            rows.append(row)
        if pictures is not None:
            save_scene_pictures(pictures, preset, objects, seed, cams, gt_all, sources)
    except Exception as err:  # recorded, and the benchmark goes on
        rows.append({**base, "source": "-", "error": f"{type(err).__name__}: {err}",
                     "traceback": traceback.format_exc(limit=3)})  # fmt: skip
    for row in rows:
        row["scene_s"] = round(time.perf_counter() - t0, 2)
    return rows


def save_scene_pictures(folder: Path, preset: str, objects: int, seed: int, cams, gt, sources) -> None:
    """Ground-truth vs predicted depth from four views with the error drawn, and the instance masks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recon.figures import colourise

    folder.mkdir(parents=True, exist_ok=True)
    picks = [20 + k for k in (0, 5, 10, 15)]  # elevation 20 degrees, four azimuths
    n_src = len(sources)
    fig, axes = plt.subplots(len(picks), 2 + 3 * n_src, figsize=(2.0 * (2 + 3 * n_src), 2.0 * len(picks)))
    vmax = float(gt.depth[gt.depth > 0].max()) if (gt.depth > 0).any() else 2.0
    vmin = float(gt.depth[gt.depth > 0].min()) if (gt.depth > 0).any() else 1.0
    for r, v in enumerate(picks):
        cols = [("GT depth", gt.depth[v], "depth"), ("GT masks", colourise(gt.masks[v]), None)]
        for name, (p_scene, _, p_ids) in sources.items():
            err = np.where((gt.depth[v] > 0) | (p_scene[v] > 0), np.abs(p_scene[v] - gt.depth[v]), np.nan)
            cols += [(f"{name} depth", p_scene[v], "depth"), (f"{name} |error| m", err, "err"),
                     (f"{name} masks", colourise(p_ids[v]), None)]  # fmt: skip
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
    fig.suptitle(f"{preset}, {objects} objects, seed {seed} (error clipped at 0.2 m)", fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / f"{preset}_{objects}obj_seed{seed}.png", dpi=110)
    plt.close(fig)


def summarize(rows: list[dict]) -> tuple[str, dict]:
    """Table 1 layout (means over scenes) and the per-object-count table, as Markdown and a dict."""
    ok = [r for r in rows if r.get("source") not in ("-", None)]
    groups: dict[tuple, list[dict]] = {}
    for r in ok:
        groups.setdefault((r["preset"], r["source"]), []).append(r)
    head = "| method | source | scenes | scene d0.05 | d0.10 | d0.20 | inst d0.05 | d0.10 | d0.20 | mask IoU |"
    lines = ["Depth accuracy (relative threshold |d - d_gt| / d_gt < delta), mask IoU; means over scenes.", "",
             head, "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    table = {}
    for (preset, source), rs in sorted(groups.items()):
        means = [float(np.nanmean([float(r[k]) for r in rs])) for k in METRIC_KEYS]
        table[f"{preset}/{source}"] = dict(zip(METRIC_KEYS, means, strict=True)) | {"scenes": len(rs)}
        lines.append(f"| {preset} | {source} | {len(rs)} | " + " | ".join(f"{m:.3f}" for m in means) + " |")
    for name, vals in PAPER_ROWS.items():
        lines.append(f"| {name} | - | 80 | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    lines += ["", "Absolute thresholds (|d - d_gt| < delta metres):", "",
              "| method | source | scene 5 cm | 10 cm | 20 cm | inst 5 cm | 10 cm | 20 cm |",
              "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for (preset, source), rs in sorted(groups.items()):
        means = [float(np.nanmean([float(r[k]) for r in rs])) for k in ABS_KEYS]
        table[f"{preset}/{source}"].update(dict(zip(ABS_KEYS, means, strict=True)))
        lines.append(f"| {preset} | {source} | " + " | ".join(f"{m:.3f}" for m in means) + " |")
    lines += ["", "Per object count (Appendix E layout):", "",
              "| method | source | objects | scene d0.05 | d0.10 | d0.20 | inst d0.05 | d0.10 | d0.20 | mask IoU "
              "| s/scene |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for (preset, source), rs in sorted(groups.items()):
        for n in sorted({int(r["objects"]) for r in rs}):
            sub = [r for r in rs if int(r["objects"]) == n]
            means = [float(np.nanmean([float(r[k]) for r in sub])) for k in METRIC_KEYS]
            secs = float(np.mean([float(r["scene_s"]) for r in sub]))
            lines.append(f"| {preset} | {source} | {n} | " + " | ".join(f"{m:.3f}" for m in means) + f" | {secs:.1f} |")
    failed = [r for r in rows if r.get("source") == "-"]
    if failed:
        lines += ["", f"{len(failed)} scene(s) failed: " + "; ".join(f"{r['objects']}/{r['seed']}: {r['error']}"
                                                                  for r in failed[:5])]  # fmt: skip
    return "\n".join(lines), table


def write_rows(path: Path, rows: list[dict]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, ROW_FIELDS, extrasaction="ignore")
        if new:
            w.writeheader()
        for r in rows:
            w.writerow({k: r.get(k, "") for k in ROW_FIELDS})


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def run_bench(preset: str, object_counts: list[int], scenes: int, out: Path, settings: BenchSettings,
              pictures_per_count: int = 1, overwrite: bool = False, progress: bool = True) -> str:  # fmt: skip
    """Run (or resume) the benchmark into `out`: scenes.csv, summary.md/json, pictures/."""
    from tqdm import tqdm

    from recon.config import available_presets

    if scenes < 1:
        raise ValueError("--scenes must be at least 1")
    if preset not in PSEUDO_PRESETS and preset not in available_presets() and not Path(preset).is_file():
        raise ValueError(
            f"unknown preset {preset!r}; available: {', '.join(available_presets() + list(PSEUDO_PRESETS))}"
        )
    out.mkdir(parents=True, exist_ok=True)
    config = {"preset": preset, "settings": settings.__dict__, "kind": "recon-bench"}
    cfg_path = out / "config.json"
    if cfg_path.exists() and not overwrite:
        old = json.loads(cfg_path.read_text())
        if old.get("kind") != "recon-bench" or old.get("settings") != json.loads(json.dumps(settings.__dict__)):
            raise ValueError(f"{out} holds results of another run ({cfg_path}); use another folder or --overwrite")
    if overwrite and (out / "scenes.csv").exists():
        (out / "scenes.csv").unlink()
    cfg_path.write_text(json.dumps(config, indent=1))
    rows = read_rows(out / "scenes.csv")
    done = {(r["preset"], int(r["objects"]), int(r["seed"])) for r in rows}
    # Seed-major order: an interrupted run still covers every object count evenly (and resumes).
    todo = [(n, s) for s in range(scenes) for n in object_counts if (preset, n, s) not in done]
    for n, s in tqdm(todo, desc=f"recon-bench {preset}", disable=not progress):
        pics = out / "pictures" if s < pictures_per_count else None
        new = run_scene(preset, n, s, settings, pics)
        write_rows(out / "scenes.csv", new)
        rows += new
    table, data = summarize(read_rows(out / "scenes.csv"))
    (out / "summary.md").write_text(table + "\n")
    (out / "summary.json").write_text(json.dumps(data, indent=1))
    return table


def compare_runs(folders: list[Path], common: bool = True) -> tuple[str, dict]:
    """Side by side: the rows of several recon-bench folders, restricted to the scenes every run has.

    Runs stop and resume, so their scene sets differ; comparing means over different scenes
    mixes the method's effect with the scenes'. With `common`, only the (objects, seed) pairs
    that every run scored are kept, and the table says how many.
    """
    if len(folders) < 1:
        raise ValueError("name at least one recon-bench folder")
    runs = []
    for folder in folders:
        rows = [r for r in read_rows(Path(folder) / "scenes.csv") if r.get("source") not in ("-", None)]
        if not rows:
            raise ValueError(f"{folder} has no scored scenes (no scenes.csv rows); is it a recon-bench folder?")
        runs.append(rows)
    keys = [{(int(r["objects"]), int(r["seed"])) for r in rows} for rows in runs]
    shared = set.intersection(*keys) if common else set.union(*keys)
    if not shared:
        raise ValueError("the runs share no scene; run them on the same --objects and --scenes, or pass --all")
    rows = [r for rs in runs for r in rs if (int(r["objects"]), int(r["seed"])) in shared]
    table, data = summarize(rows)
    counts = sorted({n for n, _ in shared})
    what = "scenes common to all runs" if common else "all scenes of each run"
    head = f"{len(shared)} {what} (object counts {', '.join(map(str, counts))}) from: " + ", ".join(map(str, folders))
    return head + "\n\n" + table, data | {"scenes": sorted(shared)}
