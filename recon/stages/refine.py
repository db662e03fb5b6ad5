"""The instance-wise refinement stage (Section 3.2, Appendix C).

After the coarse stage and the feature segmentation, only Gaussians assigned to an instance are
kept, and each instance is refined against the input views on its own:
- instance render loss: instance k rendered alone must reproduce the input pixels of the mask
  matched to k (masks matched across views by the segmentation's bipartite matching) and be
  transparent over the background; pixels of other objects are left out, since what lies behind
  an occluder is unknown;
- the scene render loss (all instances together) and the scene-level prior (Zero123 or built-in);
- an instance-level prior (text SDS or the built-in belief) with weight 0.1 for the first 100
  iterations, then 0.01;
- DBSCAN on each instance's Gaussian centres every 500 iterations, keeping the largest cluster.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import torch
from sklearn.cluster import DBSCAN

from recon.config import ReconConfig, RefineConfig
from recon.gaussians import GaussianModel
from recon.losses import mask_loss, render_loss
from recon.priors.base import Guidance, NoGuidance
from recon.rasterize import rasterize
from recon.render import render_model
from recon.stages.segment import Segmentation
from recon.training import Plateau, TrainingLoop, edit_gaussians, make_optimizer
from recon.views import Views

UNKNOWN = -2  # pixels of objects not matched to any instance
BACKGROUND = -1


def largest_cluster(points: np.ndarray, eps: float, min_samples: int = 1) -> np.ndarray:
    """Bool [N]: the points of the largest DBSCAN cluster (noise, label -1, is never kept)."""
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit(points).labels_
    valid = labels[labels >= 0]
    if len(valid) == 0:
        return np.zeros(len(points), dtype=bool)
    return labels == np.bincount(valid).argmax()


def instance_index_images(views: Views, seg: Segmentation) -> torch.Tensor:
    """[V,H,W] long: per pixel the index (into seg.instance_ids) of its matched instance, -1 background, -2 unknown."""
    out = torch.full_like(views.masks, UNKNOWN)
    out[views.masks == 0] = BACKGROUND
    for v in range(views.count):
        mapping = seg.matching[v] if v < len(seg.matching) else {}
        for mask_id, inst_id in mapping.items():
            if inst_id in seg.instance_ids:
                out[v][views.masks[v] == mask_id] = seg.instance_ids.index(inst_id)
    return out


def instance_weight(cfg: RefineConfig, step: int) -> float:
    early = step < cfg.instance_guidance_switch
    return cfg.instance_guidance_weight_start if early else cfg.instance_guidance_weight_end


def _render_index(model: GaussianModel, index: torch.Tensor, viewmats, Ks, width, height, backend, background=None):
    """Render the Gaussians at `index` with gradients to the full model's parameters."""
    m = model
    return rasterize(
        m.means[index],
        m.quats[index],
        m.scales[index],
        m.opacities[index],
        m.colors[index],
        viewmats,
        Ks,
        width,
        height,
        background=background,
        backend=backend,
    )


@dataclass
class RefineResult:
    history: list[dict] = field(default_factory=list)
    outlier_removal: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    iterations: int = 0  # done: fewer than configured when the loss reached a plateau


def remove_outliers(
    model: GaussianModel, optimizer, instance: torch.Tensor, seg: Segmentation, cfg: RefineConfig, step: int
) -> tuple[torch.Tensor, dict]:
    """Drop every Gaussian outside its instance's largest DBSCAN cluster (model and optimizer edited in place);
    returns the instance index of the Gaussians kept and the record {"step", "removed": {instance id: count}}."""
    keep_all = torch.ones(len(model), dtype=torch.bool)
    record = {"step": step, "removed": {}}
    for k in range(len(seg.instance_ids)):
        idx = torch.nonzero(instance == k).flatten().cpu()
        if len(idx) == 0:
            continue
        kept = largest_cluster(model.means.detach()[idx].cpu().numpy(), cfg.dbscan_eps, cfg.dbscan_min_samples)
        keep_all[idx[~torch.from_numpy(kept)]] = False
        record["removed"][seg.instance_ids[k]] = int((~kept).sum())
    if not keep_all.all():
        edit_gaussians(model, optimizer, keep_all.to(model.means.device), {})
        instance = instance[keep_all.to(instance.device)]
    return instance, record


@dataclass
class _InstanceStep:
    """What one refinement step's instance terms read: the model, each Gaussian's instance, the views."""

    model: GaussianModel
    instance: torch.Tensor  # [N] index into seg.instance_ids
    index_images: torch.Tensor  # [V, H, W] (instance_index_images)
    views: Views
    viewmats: torch.Tensor  # [V, 4, 4] the views' world-to-camera matrices (computed once)
    seg: Segmentation
    backend: str


def _instance_terms(
    s: _InstanceStep, background: torch.Tensor, instance_guidance: Guidance | None, prior_step: int
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Per instance: the error of its Gaussians rendered alone against its matched mask's pixels (transparent over
    the background, other objects' pixels left out: unknown behind them), and its instance prior's term."""
    model, views, backend = s.model, s.views, s.backend
    W, H = views.size
    viewmats, Ks = s.viewmats, views.K
    render_terms, prior_terms = [], []
    use_instance_prior = instance_guidance is not None and not isinstance(instance_guidance, NoGuidance)
    if use_instance_prior:
        instance_guidance.prepare(model, prior_step)
    for k in range(len(s.seg.instance_ids)):
        idx = torch.nonzero(s.instance == k).flatten()
        if len(idx) == 0:
            continue
        own = s.index_images == k
        valid = own | (s.index_images == BACKGROUND)  # other objects' pixels: unknown behind them
        if own.any():
            out_k = _render_index(model, idx, viewmats, Ks, W, H, backend, background)
            target_k = torch.where(own[..., None], views.rgb, background.expand_as(views.rgb))
            err = ((out_k.rgb - target_k) ** 2).mean(-1) + (out_k.alpha - own.float()) ** 2
            render_terms.append(err[valid].mean())
        if use_instance_prior:

            def render_instance(vm, ks, w, h, bg=None, _idx=idx):
                return _render_index(model, _idx, vm, ks, w, h, backend, bg)

            inst_id = s.seg.instance_ids[k]
            term = instance_guidance.instance_loss(
                render_instance, model.means[idx], inst_id, s.seg.labels[inst_id], prior_step
            )
            if term is not None:
                prior_terms.append(term)
    return render_terms, prior_terms


def train_refine(
    model: GaussianModel,
    seg: Segmentation,
    views: Views,
    config: ReconConfig,
    guidance: Guidance | None = None,
    instance_guidance: Guidance | None = None,
    generator: torch.Generator | None = None,
    progress: bool = True,
    step_offset: int = 0,
) -> tuple[GaussianModel, torch.Tensor, RefineResult]:
    """Refine the segmented instances; returns the model (assigned Gaussians only), its instance index [N], history.

    step_offset: the priors see iteration step_offset + step (their schedules span both stages).
    """
    cfg = config.refine
    guidance = guidance or NoGuidance()
    generator = generator or torch.Generator().manual_seed(config.seed)
    keep = seg.assignment >= 0
    model = model.subset(keep.cpu()).to(views.rgb.device)
    for p in model.parameters():
        p.requires_grad_(True)
    instance = seg.assignment[keep].to(views.rgb.device).clone()
    optimizer = make_optimizer(model, config)
    for group in optimizer.param_groups:
        group["lr"] *= cfg.lr_scale
    viewmats = views.viewmats
    state = _InstanceStep(model, instance, instance_index_images(views, seg), views, viewmats, seg, config.backend)
    W, H = views.size
    result = RefineResult()
    start = time.perf_counter()

    for prior in {id(p): p for p in (guidance, instance_guidance) if p is not None}.values():
        prior.begin_stage("refine", step_offset, cfg.iterations)  # the SDS t schedule spans this stage
    plateau = Plateau(cfg.plateau_window, cfg.plateau_tolerance, cfg.plateau_min_iterations)
    loop = TrainingLoop("refinement", "refine", views, cfg.iterations, cfg.background, generator, progress, plateau)
    for step in loop:
        if step > 0 and step % cfg.dbscan_every == 0:
            state.instance, record = remove_outliers(model, optimizer, state.instance, seg, cfg, step)
            result.outlier_removal.append(record)
        background, target = loop.target()
        out = render_model(model, viewmats, views.K, W, H, config.backend, background, features=False)
        terms = {
            "render": cfg.render_weight * render_loss(out.rgb, target),
            "mask": cfg.mask_weight * mask_loss(out.alpha, views.masks),
        }
        inst_terms, inst_prior = _instance_terms(state, background, instance_guidance, step_offset + step)
        if inst_terms:
            terms["instance_render"] = cfg.instance_render_weight * torch.stack(inst_terms).mean()
        if inst_prior:
            terms["instance_guidance"] = instance_weight(cfg, step) * torch.stack(inst_prior).sum()
        loop.add_guidance(terms, guidance, cfg.guidance_weight, model, step_offset + step)
        loop.step(step, model, optimizer, terms, out, target)
    result.history = loop.history
    result.iterations = loop.ran
    if cfg.iterations > 0:
        state.instance, record = remove_outliers(model, optimizer, state.instance, seg, cfg, loop.ran)
        result.outlier_removal.append(record)
    result.seconds = time.perf_counter() - start
    return model, state.instance, result
