"""The coarse stage (Section 3.1, Appendix B): fit Gaussians with instance features to the input views."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import torch
from scipy.spatial import cKDTree

from recon.config import CoarseConfig, ReconConfig
from recon.gaussians import GaussianModel
from recon.losses import contrastive_loss, mask_loss, render_loss, sifr_from_model, spatial_similarity
from recon.priors.base import Guidance, NoGuidance
from recon.render import render_model
from recon.strategy import DensifyStrategy
from recon.training import Plateau, TrainingLoop, make_optimizer
from recon.views import Views, Workspace


def render_weight(cfg: CoarseConfig, step: int) -> float:
    """lambda_render: start value until ramp_begin, linear to end value by ramp_end, then fixed."""
    if step <= cfg.render_ramp_begin:
        return cfg.render_weight_start
    if step >= cfg.render_ramp_end:
        return cfg.render_weight_end
    t = (step - cfg.render_ramp_begin) / max(1, cfg.render_ramp_end - cfg.render_ramp_begin)
    return cfg.render_weight_start + t * (cfg.render_weight_end - cfg.render_weight_start)


@dataclass
class CoarseResult:
    history: list[dict] = field(default_factory=list)
    densify: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    backend: str = ""
    iterations: int = 0  # done: fewer than configured when the loss reached a plateau


class _Neighbours:
    """kNN lists of the Gaussian centres, rebuilt every `every` steps or when the count changes."""

    def __init__(self, every: int) -> None:
        self.every, self.step, self.k, self.index = every, -1, 0, None

    def get(self, means: torch.Tensor, k: int, step: int) -> torch.Tensor:
        n = means.shape[0]
        if self.index is None or self.index.shape[0] != n or self.k != k or step - self.step >= self.every:
            pts = means.detach().cpu().numpy()
            _, idx = cKDTree(pts).query(pts, k=min(k, n))
            self.index = torch.as_tensor(idx.reshape(n, -1), device=means.device)
            self.step, self.k = step, k
        return self.index


def train_coarse(
    model: GaussianModel,
    views: Views,
    workspace: Workspace,
    config: ReconConfig,
    guidance: Guidance | None = None,
    generator: torch.Generator | None = None,
    progress: bool = True,
) -> tuple[GaussianModel, CoarseResult]:
    """Run `config.coarse.iterations` steps; returns the trained model and the loss history."""
    cfg = config.coarse
    guidance = guidance or NoGuidance()
    generator = generator or torch.Generator().manual_seed(config.seed)
    optimizer = make_optimizer(model, config)
    strategy = DensifyStrategy(config.strategy, workspace)
    neighbours = _Neighbours(cfg.knn_every)
    # Coarse to fine: the first low_resolution_until iterations fit the views at low_resolution (long side).
    low = None
    if 0 < cfg.low_resolution < max(views.size) and cfg.low_resolution_until > 0:
        low = views.resized(cfg.low_resolution)
    cameras = {id(v): (v.viewmats, v.K) for v in (views, low) if v is not None}
    result = CoarseResult()
    start = time.perf_counter()
    guidance.begin_stage("coarse", 0, cfg.iterations)  # the SDS t schedule spans this stage
    plateau = Plateau(cfg.plateau_window, cfg.plateau_tolerance, cfg.plateau_min_iterations)
    loop = TrainingLoop("coarse", "coarse", views, cfg.iterations, cfg.background, generator, progress, plateau)
    for step in loop:
        fit = low if low is not None and step < cfg.low_resolution_until else views
        viewmats, Ks = cameras[id(fit)]
        W, H = fit.size
        background, target = loop.target(fit)
        out = render_model(model, viewmats, Ks, W, H, config.backend, background)
        result.backend = out.backend
        terms = {
            "render": render_weight(cfg, step) * render_loss(out.rgb, target),
            "mask": cfg.mask_weight * mask_loss(out.alpha, fit.masks),
        }
        if step >= cfg.feature_losses_start:
            if cfg.contrastive_weight > 0:
                cc = sum(
                    contrastive_loss(
                        out.features[v], fit.masks[v], cfg.contrastive_pixels, generator, cfg.include_background
                    )
                    for v in range(fit.count)
                )
                terms["contrastive"] = cfg.contrastive_weight * cc
            if cfg.sifr_weight > 0:
                nb = neighbours.get(model.means, cfg.sifr_neighbours, step)
                sample = torch.randperm(len(model), generator=generator)[: cfg.sifr_samples]
                terms["sifr"] = (
                    cfg.sifr_weight
                    * cfg.sifr_length_unit**2
                    * sifr_from_model(
                        model.means,
                        model.quats,
                        model.scales,
                        model.opacities,
                        model.features,
                        nb,
                        sample,
                        cfg.sifr_metric_d,
                    )
                )
            if cfg.spatial_weight > 0:
                nb = neighbours.get(model.means, cfg.spatial_neighbours + 1, step)[:, 1:]
                terms["spatial"] = cfg.spatial_weight * spatial_similarity(
                    model.means, model.features, nb, cfg.spatial_samples, generator
                )
        loop.add_guidance(terms, guidance, cfg.guidance_weight, model, step)
        loop.step(step, model, optimizer, terms, out, target, strategy, size=fit.size)
    result.history = loop.history
    result.densify = strategy.history
    result.iterations = loop.ran
    result.seconds = time.perf_counter() - start
    return model, result
