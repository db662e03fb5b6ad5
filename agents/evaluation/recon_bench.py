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

import time
import traceback
from pathlib import Path

import numpy as np

from agents.evaluation.bench.pictures import picture_stem, save_scene_pictures
from agents.evaluation.bench.rows import FAILED, OK, ROW_FIELDS, SCENES, read_rows, write_rows
from agents.evaluation.bench.scoring import (
    ABS_KEYS,
    METRIC_KEYS,
    SHIFT_M,
    SURFACE_KEYS,
    BenchSettings,
    bbox_cylinders,
    bench_cameras,
    gaussian_predictions,
    mesh_predictions,
    score,
    visual_hull_meshes,
)
from agents.evaluation.bench.tables import PAPER_ROWS, compare_runs, pictures_section, summarize
from agents.evaluation.run_folder import RunFolder, atomic_write, atomic_write_json
from recon.metrics import CHAMFER_CAP_M, surface_samples

__all__ = [  # the benchmark's names, importable from here as before its parts moved to agents.evaluation.bench
    "ABS_KEYS",
    "BENCH_SPLITS",
    "CHAMFER_CAP_M",
    "METRIC_KEYS",
    "PAPER_ROWS",
    "PSEUDO_PRESETS",
    "ROW_FIELDS",
    "SURFACE_KEYS",
    "BenchSettings",
    "compare_runs",
    "read_rows",
    "run_bench",
    "run_scene",
    "summarize",
    "write_rows",
]
PSEUDO_PRESETS = ("oracle", "oracle_shifted", "oracle_bbox_cylinders", "visual_hull")
BENCH_SPLITS = ("easy", "hard", "all", "train")  # "all": the easy and the hard scenes; "test" is read as "easy"


def run_scene(
    preset: str,
    objects: int,
    seed: int,
    s: BenchSettings,
    pictures: Path | None = None,
    split: str | None = None,
    recon=None,
) -> list[dict]:
    """Rows (one per prediction source) for one scene of `split` (the settings' first); a failure is a row with its
    error (status "failed"). `recon`: the resolved ReconConfig to reconstruct with (the rows keep `preset` as their
    label); None: the preset's own."""
    t0 = time.perf_counter()
    split = split or s.scene_splits[0]
    base = {"preset": preset, "split": split, "objects": objects, "seed": seed}
    obs, info, gt = _reset(objects, seed, s, split)
    lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)
    cams = bench_cameras(0.5 * (lower + upper), s)
    gt_all = gt.render(cams)
    gt_inst = {i: gt.render(cams, [i]).depth for i in gt.instances}
    gt_samples = {i: surface_samples(m, seed=i) for i, m in gt.meshes().items()}
    rows = []
    try:
        sources, meshes_of, n_inst, lost, recon_s = _predict(preset, obs, info, gt, cams, recon)
        for source, (p_scene, p_inst, p_ids) in sources.items():
            scored = score(
                p_scene, p_inst, p_ids, gt_all.depth, gt_inst, gt_all.masks, meshes_of.get(source), gt_samples
            )
            row = {**base, "source": source, **scored}
            row.update(instances=n_inst, lost=lost, recon_s=round(recon_s, 2), error="" if n_inst else "no instance")
            rows.append(row | {"status": OK})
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
            {
                **base,
                "source": "",
                "status": FAILED,
                "error": f"{type(err).__name__}: {err}",
                "traceback": traceback.format_exc(limit=3),
            }
        )
    for row in rows:
        row["scene_s"] = round(time.perf_counter() - t0, 2)
    return rows


def _reset(objects: int, seed: int, s: BenchSettings, split: str):
    """The scene: the env's observation and reset info, and its ground truth."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401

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
    return obs, info, gt


def _predict(preset: str, obs: dict, info: dict, gt, cams, recon=None) -> tuple[dict, dict, int, int, float]:
    """The preset's predictions of the scene: per source (scene depth, per-instance depth, instance ids), the
    meshes per source, the instances kept and lost, the reconstruction's seconds."""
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
        config = recon if recon is not None else preset
        result = reconstruct(given.views, given.labels, given.workspace, config, progress=False, shared_ids=True)
        recon_s = time.perf_counter() - t
        # Named as the observation names them (the env's ids with masks): pictures colour each object as the
        # ground truth does. Scoring matches instances by overlap, so it does not depend on names.
        result = result.renamed(given.source_ids)
        kept = {i.id: i.mesh for i in result.instances if not i.lost}
        sources = {"gaussians": gaussian_predictions(result, cams), "mesh": mesh_predictions(kept, cams)}
        meshes_of["mesh"] = kept
        n_inst, lost = len(kept), sum(i.lost for i in result.instances)
    return sources, meshes_of, n_inst, lost, recon_s


def check_bench(preset: str, scenes: int, settings: BenchSettings, recon=None) -> None:
    """Raise ValueError naming the first bad argument, before anything is written."""
    from dreamgrasp_env.envs.shelf_env import OBS_MODES  # here: importing the env module loads pybullet
    from recon.config import available_presets

    if scenes < 1:
        raise ValueError("--scenes must be at least 1")
    if settings.seed0 < 0:
        raise ValueError(f"--seed0 must be >= 0, got {settings.seed0}")
    if settings.obs_mode not in OBS_MODES:
        raise ValueError(f"unknown obs_mode {settings.obs_mode!r}; known: {', '.join(OBS_MODES)}")
    known = recon is not None or preset in PSEUDO_PRESETS or preset in available_presets() or Path(preset).is_file()
    if not known:
        raise ValueError(
            f"unknown preset {preset!r}; available: {', '.join(available_presets() + list(PSEUDO_PRESETS))}"
        )
    if settings.split not in (*BENCH_SPLITS, "test"):
        raise ValueError(f"unknown split {settings.split!r}; known: {', '.join(BENCH_SPLITS)}")


def _recorded_identity(old: dict) -> dict:
    """The identity of the recon-bench run whose config.json is `old` (keys older folders lack at their defaults)."""
    settings = {"obs_mode": "rgb+masks", "seed0": 0, **old.get("settings", {})}
    settings["split"] = "easy" if settings.get("split") == "test" else settings.get("split")
    return {"kind": old.get("kind"), **settings, "recon": old.get("recon")}


def run_bench(
    preset: str,
    object_counts: list[int],
    scenes: int,
    out: Path,
    settings: BenchSettings,
    pictures_per_count: int = 1,
    overwrite: bool = False,
    progress: bool = True,
    recon=None,
) -> str:
    """Run (or resume) the benchmark into `out`: scenes.csv, summary.md/json, pictures/. The folder is locked
    while the run writes it; config.json records the settings, the versions and the source commit. A folder of
    another run (another kind, other settings, another resolved `recon` config) is refused unless `overwrite`.
    `recon`: the resolved ReconConfig the scenes reconstruct with (`preset` their rows' label); None: the preset's."""
    check_bench(preset, scenes, settings, recon)
    recon_dict = None if recon is None else recon.to_dict()
    identity = {"kind": "recon-bench", **settings.__dict__, "recon": recon_dict}
    folder = RunFolder(out, identity, SCENES, overwrite=overwrite, recorded=_recorded_identity)
    with folder:
        record = {"preset": preset, "settings": settings.__dict__, "kind": "recon-bench", "recon": recon_dict}
        folder.write_config(record, indent=1)
        _run_scenes(preset, object_counts, scenes, folder, settings, pictures_per_count, progress, recon)
        table, data = summarize(folder.rows())
        table += pictures_section(out)
        data["obs_mode"] = settings.obs_mode
        if settings.obs_mode == "rgb":
            table += (
                "\n\n*Input: the two RGB images alone (obs_mode rgb): instance masks, cross-view ids and labels "
                "from the shelf segmenter, not the simulator.*"
            )
        atomic_write(out / "summary.md", table + "\n")
        atomic_write_json(out / "summary.json", data, indent=1)
    return table


def _run_scenes(
    preset: str,
    object_counts: list[int],
    scenes: int,
    folder: RunFolder,
    settings: BenchSettings,
    pictures_per_count: int,
    progress: bool,
    recon=None,
) -> None:
    """The scenes not yet in the folder, each scene's rows (one per source) appended together."""
    from tqdm import tqdm

    from agents import interrupt

    folder.resume()
    # Seed-major order: an interrupted run still covers every object count (and split) evenly, and resumes.
    seeds = range(settings.seed0, settings.seed0 + scenes)
    wanted = [(preset, sp, n, s) for s in seeds for sp in settings.scene_splits for n in object_counts]
    try:
        for _, sp, n, s in tqdm(folder.todo(wanted), desc=f"recon-bench {preset}", disable=not progress):
            pics = folder.path / "pictures" if s < settings.seed0 + pictures_per_count else None
            folder.append(run_scene(preset, n, s, settings, pics, sp, recon))
    except interrupt.Interrupted as stop:  # the scenes written so far stay; the same command runs the rest
        stop.progress = folder.progress(wanted)
        raise
