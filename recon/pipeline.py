"""`reconstruct`: posed RGB views + instance masks + labels -> instance-wise Gaussians, meshes and hulls."""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import trimesh

from recon.association import associate_views
from recon.config import ReconConfig, from_dict, load_preset
from recon.figures import save_views_figure
from recon.gaussians import GaussianModel, init_model
from recon.guidance import make_guidance
from recon.priors.beliefs import silhouette_beliefs
from recon.priors.shelf import ShelfPrior
from recon.render import render_model
from recon.stages.coarse import CoarseResult, train_coarse
from recon.stages.refine import RefineResult, train_refine
from recon.stages.segment import Segmentation, segment
from recon.tsdf import tsdf_fuse, views_around_box
from recon.views import Views, Workspace, make_views


@dataclass
class ReconInstance:
    """One reconstructed object: its id (the representative view's mask id), label, Gaussians, mesh and hull."""

    id: int
    label: str
    gaussians: GaussianModel
    mesh: trimesh.Trimesh | None
    hull: trimesh.Trimesh | None
    from_prior: bool = False  # the mesh is the carved two-view hull (built-in prior): the Gaussians kept none of it
    alternatives: np.ndarray | None = None  # [Q, 3] surface samples of shapes the views allow too (prior "auto")

    @property
    def lost(self) -> bool:
        """True when no Gaussian or no surface was left for this instance."""
        return self.mesh is None or len(self.mesh.faces) == 0


@dataclass
class Reconstruction:
    instances: list[ReconInstance]
    scene_mesh: trimesh.Trimesh | None
    model: GaussianModel
    segmentation: Segmentation
    views: Views  # the (resized) views the model was fitted to
    workspace: Workspace
    config: ReconConfig
    timings: dict[str, float]
    backend: str
    device: str
    guidance: str
    coarse: CoarseResult
    versions: dict[str, str] = field(default_factory=dict)
    instance_guidance: str = "none"
    refine: RefineResult | None = None
    priors: dict[str, Any] = field(default_factory=dict)  # what each prior ran with (beliefs, weights folder)
    # Process CPU seconds per stage (both cores busy: up to twice the wall seconds; far less: the CPU was shared).
    cpu_timings: dict[str, float] = field(default_factory=dict)

    def instance(self, instance_id: int) -> ReconInstance:
        for inst in self.instances:
            if inst.id == instance_id:
                return inst
        raise KeyError(f"no instance {instance_id}; have {[i.id for i in self.instances]}")

    def renamed(self, ids: dict[int, int]) -> Reconstruction:
        """This reconstruction with every instance id (instances, segmentation, view masks) mapped through `ids`.

        The one translation from the ids a reconstruction was run on (e.g. canonical ones) to a caller's; an id
        missing from `ids` raises, so a forgotten translation cannot pass an id through unchanged.
        """
        have = set(self.segmentation.instance_ids) | {i.id for i in self.instances}
        masks = self.views.masks
        have |= {int(i) for i in torch.unique(masks).tolist() if i != 0}
        missing = sorted(have - set(ids))
        if missing:
            raise ValueError(f"no new id for instance(s) {missing}; the mapping names {sorted(ids)}")
        lookup = torch.zeros(int(masks.max()) + 1, dtype=masks.dtype)
        for old, new in ids.items():
            if old < len(lookup):
                lookup[old] = new
        seg = self.segmentation
        segmentation = replace(
            seg,
            instance_ids=[ids[i] for i in seg.instance_ids],
            labels={ids[i]: label for i, label in seg.labels.items()},
            matching=[{ids[mask]: ids[i] for mask, i in m.items()} for m in seg.matching],
            unmatched=[[ids[mask] for mask in u] for u in seg.unmatched],
        )
        return replace(
            self,
            instances=[replace(inst, id=ids[inst.id]) for inst in self.instances],
            segmentation=segmentation,
            views=replace(self.views, masks=lookup[masks]),
        )

    def summary(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "seed": self.config.seed,
            "backend": self.backend,
            "device": self.device,
            "guidance": self.guidance,
            "instance_guidance": self.instance_guidance,
            "priors": self.priors,
            "timings_s": self.timings,
            "cpu_timings_s": self.cpu_timings,
            "versions": self.versions,
            "workspace": self.workspace.as_dict(),
            "gaussians": len(self.model),
            "instances": [
                {
                    "id": inst.id,
                    "label": inst.label,
                    "gaussians": len(inst.gaussians),
                    "lost": inst.lost,
                    "from_prior": inst.from_prior,
                    "mesh_vertices": 0 if inst.mesh is None else len(inst.mesh.vertices),
                    "hull_volume_m3": None if inst.hull is None else float(inst.hull.volume),
                    "bounds": None if inst.lost else inst.mesh.bounds.tolist(),
                }
                for inst in self.instances
            ],
            "mask_matching": [{str(k): v for k, v in m.items()} for m in self.segmentation.matching],
            "unmatched_masks": self.segmentation.unmatched,
            "densification": self.coarse.densify,
            "history": self.coarse.history,
            "refine_history": [] if self.refine is None else self.refine.history,
            "outlier_removal": [] if self.refine is None else self.refine.outlier_removal,
        }

    def save(self, out: str | Path, overwrite: bool = False) -> Path:
        """Write gaussians.ply (3DGS layout), per-instance PLY/OBJ/hull OBJ, scene.obj, summary.json, views.png."""
        out = Path(out)
        if (out / "summary.json").exists() and not overwrite:
            raise FileExistsError(f"{out} already holds a reconstruction; pass overwrite=True (or --overwrite)")
        (out / "instances").mkdir(parents=True, exist_ok=True)
        self.model.save_ply(out / "gaussians.ply")
        for inst in self.instances:
            stem = out / "instances" / f"{inst.id:03d}_{inst.label.replace(' ', '_')}"
            inst.gaussians.save_ply(f"{stem}.ply")
            if not inst.lost:
                inst.mesh.export(f"{stem}.obj")
                inst.hull.export(f"{stem}_hull.obj")
        if self.scene_mesh is not None and len(self.scene_mesh.faces):
            self.scene_mesh.export(out / "scene.obj")
        (out / "summary.json").write_text(json.dumps(self.summary(), indent=1))
        save_views_figure(self, out / "views.png")
        return out


class StageClock:
    """Wall and process-CPU seconds per stage: `lap(name)` closes the stage that ran since the last lap."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._start = self._last = (time.perf_counter(), time.process_time())

    def lap(self, name: str) -> None:
        now = (time.perf_counter(), time.process_time())
        self.wall[name], self.cpu[name] = now[0] - self._last[0], now[1] - self._last[1]
        self._last = now

    def finish(self) -> None:
        self.wall["total"] = time.perf_counter() - self._start[0]
        self.cpu["total"] = time.process_time() - self._start[1]


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in (
        "dreamgrasp",
        "torch",
        "numpy",
        "scipy",
        "trimesh",
        "scikit-image",
        "scikit-learn",
        "diffusers",
        "transformers",
    ):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def resolve_config(config: ReconConfig | str | dict | None) -> ReconConfig:
    if config is None:
        return load_preset("cgc_fast")
    if isinstance(config, ReconConfig):
        return config
    if isinstance(config, dict):
        return from_dict(ReconConfig, config, "recon")
    return load_preset(config)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name not in ("cpu", "cuda"):
        raise ValueError(f"unknown device {name!r}; choose auto, cpu or cuda")
    if name == "cuda" and not torch.cuda.is_available():
        raise RuntimeError("device 'cuda' requested but CUDA is not available")
    return torch.device(name)


def believed_solids(guidance, views: Views, workspace: Workspace, config: ReconConfig) -> dict:
    """The built-in prior's believed solids (by mask id) for init "belief": the scene prior's own when it is
    the built-in one (fitted here once, and used by its losses too), else fitted from the silhouettes."""
    if isinstance(guidance, ShelfPrior):
        guidance.prepare(None, 0)
        return guidance.beliefs
    floor_z = float(workspace.lower[2]) if config.prior.floor_z is None else float(config.prior.floor_z)
    return silhouette_beliefs(views.to("cpu"), workspace, floor_z, config.prior)


def _alternative_points(beliefs: dict | None, instance_id: int) -> np.ndarray | None:
    """The surface samples of the other shape hypotheses the prior found plausible for one instance."""
    belief = (beliefs or {}).get(instance_id)
    if belief is None or not belief.alternatives:
        return None
    return np.concatenate(list(belief.alternatives.values()))


def gaussian_box(gaussians: GaussianModel, ws: Workspace, quantile: float) -> tuple[np.ndarray, np.ndarray]:
    """The box of the Gaussians' centres (between the quantile and 1 - quantile), grown by 3 median Gaussian
    radii and clipped to the workspace."""
    pts = gaussians.means.detach().numpy()
    margin = 3 * float(gaussians.scales.detach().max(dim=1).values.median())
    lower = np.maximum(np.quantile(pts, quantile, axis=0) - margin, ws.lower)
    upper = np.minimum(np.quantile(pts, 1 - quantile, axis=0) + margin, ws.upper)
    return lower, upper


@torch.no_grad()
def gaussians_to_mesh(
    gaussians: GaussianModel, lower: np.ndarray, upper: np.ndarray, cfg, backend: str, voxel_size: float
) -> trimesh.Trimesh:
    """Depth renders from views all around the box, fused with TSDF."""
    Ks, viewmats = views_around_box(lower, upper, cfg.views, cfg.resolution)
    Ks_t, V_t = torch.tensor(Ks, dtype=torch.float32), torch.tensor(viewmats, dtype=torch.float32)
    out = render_model(gaussians, V_t, Ks_t, cfg.resolution, cfg.resolution, backend, features=False)
    depth = torch.where(out.alpha > cfg.alpha_threshold, out.depth, torch.zeros_like(out.depth)).numpy()
    return tsdf_fuse(depth, Ks, viewmats, lower, upper, voxel_size, cfg.truncation)


def make_priors(config: ReconConfig, fitted: Views, ws: Workspace, generator: torch.Generator):
    """(scene guidance, instance guidance or None when there is no refinement); one built-in belief serves both
    roles when both are "builtin"."""
    guidance = make_guidance(config.guidance, config, fitted, ws, generator, role="scene")
    if config.refine.iterations <= 0:
        return guidance, None
    if config.instance_guidance == config.guidance == "builtin":
        return guidance, guidance
    return guidance, make_guidance(config.instance_guidance, config, fitted, ws, generator, role="instance")


def _prior_summaries(guidance, instance_guidance) -> dict[str, Any]:
    """What each prior ran with, by role (priors without a summary left out)."""
    priors = {}
    for role, prior in (("scene", guidance), ("instance", instance_guidance)):
        summary = None if prior is None else prior.summary()
        if summary is not None:
            priors[role] = summary
    return priors


def export_instances(
    model: GaussianModel,
    seg: Segmentation,
    assignment: torch.Tensor,
    ws: Workspace,
    config: ReconConfig,
    guidance,
    beliefs: dict | None,
    step: int,
) -> list[ReconInstance]:
    """Per instance its Gaussians, their fused mesh and its convex hull; an instance the Gaussians lost (a mostly
    hidden object) takes the prior's fallback mesh (the carved hull), flagged `from_prior`."""
    instances = []
    for k, inst_id in enumerate(seg.instance_ids):
        members = model.subset(assignment.cpu() == k)
        mesh = hull = None
        if len(members) > 0:
            lower, upper = gaussian_box(members, ws, 0.005)
            mesh = gaussians_to_mesh(members, lower, upper, config.export, config.backend, config.export.voxel_size)
            hull = mesh.convex_hull if len(mesh.faces) else None
        lost = mesh is None or len(mesh.faces) == 0
        fallback = guidance.fallback_mesh(inst_id, model, step) if lost else None
        from_prior = fallback is not None
        if from_prior:  # the Gaussians lost it (a mostly hidden object): the carved hull stands in, flagged
            mesh = fallback
            hull = mesh.convex_hull
        instances.append(
            ReconInstance(
                inst_id, seg.labels[inst_id], members, mesh, hull, from_prior, _alternative_points(beliefs, inst_id)
            )
        )
    return instances


def export_scene(model: GaussianModel, ws: Workspace, config: ReconConfig) -> trimesh.Trimesh | None:
    """The visible Gaussians' mesh, fused over their box, not the whole (mostly empty) workspace; None without any."""
    visible = model.subset(model.opacities.detach() > config.segmentation.min_opacity)
    if not len(visible):
        return None
    lower, upper = gaussian_box(visible, ws, 0.0)
    return gaussians_to_mesh(visible, lower, upper, config.export, config.backend, config.export.scene_voxel_size)


def reconstruct(
    views,
    labels: dict[int, str] | None,
    workspace,
    config: ReconConfig | str | dict | None = None,
    progress: bool = True,
    shared_ids: bool = False,
) -> Reconstruction:
    """Fit Gaussians to the views (coarse stage), segment instances, and export meshes and hulls.

    views: dict or Views with rgb [V,H,W,3] (uint8 or float), masks [V,H,W] (0 = background),
    K [V,3,3], cam2world [V,4,4]; labels: mask id -> text; workspace: (lower, upper) box or dict.
    shared_ids: the masks' ids already name the same instance in every view (the simulator's masks, or the RGB
    path's own association), so they are kept; otherwise `recon.association` matches the views' instances, and
    an instance it cannot match becomes two (a textured pack behind another, hard split, 5 objects seed 100).
    """
    clock = StageClock()
    config = resolve_config(config)
    views_in, labels = make_views(views, labels)
    ws = Workspace.from_any(workspace)
    if not shared_ids:
        views_in, labels = associate_views(views_in, labels, ws, config.segmentation.representative_view)
    device = resolve_device(config.device)
    fitted = views_in.resized(config.resolution).to(device)
    generator = torch.Generator().manual_seed(config.seed)
    torch.manual_seed(config.seed)
    guidance, instance_guidance = make_priors(config, fitted, ws, generator)
    if progress:
        inst_name = instance_guidance.name if instance_guidance is not None else "-"
        stages = f"coarse {config.coarse.iterations} + refine {config.refine.iterations} iterations"
        print(f"recon {config.name}: scene prior {guidance.name}, instance prior {inst_name}, {stages}", flush=True)
    solids = None
    if config.model.init == "belief":
        solids = believed_solids(guidance, fitted, ws, config)
    model = init_model(fitted.to("cpu"), ws, config.model, generator, solids).to(device)
    clock.lap("init")
    model, coarse = train_coarse(model, fitted, ws, config, guidance, generator, progress)
    clock.lap("coarse")
    seg = segment(model, fitted, labels, config.segmentation, config.backend)
    clock.lap("segment")
    refined = None
    assignment = seg.assignment
    if config.refine.iterations > 0:
        model, assignment, refined = train_refine(
            model, seg, fitted, config, guidance, instance_guidance, generator, progress, step_offset=coarse.iterations
        )
        seg.assignment = assignment
        clock.lap("refine")
    priors = _prior_summaries(guidance, instance_guidance)
    beliefs = solids if solids is not None else getattr(guidance, "beliefs", None)
    model_cpu = model.to("cpu")
    instances = export_instances(model_cpu, seg, assignment, ws, config, guidance, beliefs, coarse.iterations)
    clock.lap("export_instances")
    scene = export_scene(model_cpu, ws, config)
    clock.lap("export_scene")
    clock.finish()
    return Reconstruction(
        instances,
        scene,
        model_cpu,
        seg,
        fitted.to("cpu"),
        ws,
        config,
        clock.wall,
        coarse.backend,
        str(device),
        guidance.name,
        coarse,
        _versions(),
        "none" if instance_guidance is None else instance_guidance.name,
        refined,
        priors,
        clock.cpu,
    )
