"""The coarse stage (Section 3.1, Appendix B): fit Gaussians with instance features to the input views."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import torch
from scipy.spatial import cKDTree
from tqdm import tqdm

from recon.config import CoarseConfig, ReconConfig
from recon.gaussians import GaussianModel
from recon.guidance import Guidance, NoGuidance
from recon.losses import contrastive_loss, mask_loss, render_loss, sifr_from_model, spatial_similarity
from recon.rasterize import RenderOutput, rasterize
from recon.strategy import DensifyStrategy
from recon.views import Views, Workspace


class ReconDiverged(RuntimeError):
    """A loss became NaN or inf; the message names the iteration and the term."""


def render_weight(cfg: CoarseConfig, step: int) -> float:
    """lambda_render: start value until ramp_begin, linear to end value by ramp_end, then fixed."""
    if step <= cfg.render_ramp_begin:
        return cfg.render_weight_start
    if step >= cfg.render_ramp_end:
        return cfg.render_weight_end
    t = (step - cfg.render_ramp_begin) / max(1, cfg.render_ramp_end - cfg.render_ramp_begin)
    return cfg.render_weight_start + t * (cfg.render_weight_end - cfg.render_weight_start)


def make_optimizer(model: GaussianModel, config: ReconConfig) -> torch.optim.Adam:
    o = config.optim
    lrs = {
        "means": o.lr_means, "log_scales": o.lr_scales, "quats": o.lr_quats,
        "opacity_logits": o.lr_opacities, "color_logits": o.lr_colors, "features": o.lr_features,
    }  # fmt: skip
    return torch.optim.Adam([{"params": [model.params[k]], "lr": lr, "name": k} for k, lr in lrs.items()], eps=1e-15)


def render_model(
    model: GaussianModel, viewmats, Ks, width: int, height: int, backend: str, background=None, features=True
) -> RenderOutput:
    """Render the model's Gaussians (features with geometry detached, as the paper's feature losses need)."""
    return rasterize(
        model.means, model.quats, model.scales, model.opacities, model.colors, viewmats, Ks, width, height,
        features=model.features if features else None, background=background, backend=backend,
        detach_feature_geometry=True,
    )  # fmt: skip


def check_finite(terms: dict[str, torch.Tensor], stage: str, step: int) -> torch.Tensor:
    """The summed loss, or ReconDiverged naming the stage, the iteration and the non-finite terms."""
    loss = sum(terms.values())
    if not torch.isfinite(loss):
        bad = [k for k, v in terms.items() if not torch.isfinite(v)]
        raise ReconDiverged(f"{stage} stage diverged at iteration {step}: non-finite {', '.join(bad)} loss")
    return loss


def normalise_quats(model: GaussianModel) -> None:
    with torch.no_grad():
        model.params["quats"].data = torch.nn.functional.normalize(model.params["quats"].data, dim=-1)


def log_step(history: list[dict], step: int, last: int, model: GaussianModel, rgb, target, terms, bar) -> None:
    """Every 10th and the last iteration: Gaussian count, input-view PSNR and each loss term."""
    if step % 10 == 0 or step == last:
        mse = torch.nn.functional.mse_loss(rgb.detach(), target).item()
        record = {"step": step, "n": len(model), "psnr": -10 * math.log10(max(mse, 1e-10))}
        record.update({k: float(v.detach()) for k, v in terms.items()})
        history.append(record)
        bar.set_postfix(n=len(model), psnr=f"{record['psnr']:.1f}")


@dataclass
class CoarseResult:
    history: list[dict] = field(default_factory=list)
    densify: list[dict] = field(default_factory=list)
    seconds: float = 0.0
    backend: str = ""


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
    W, H = views.size
    viewmats, Ks = views.viewmats, views.K
    object_mask = (views.masks > 0).float()[..., None]
    result = CoarseResult()
    start = time.perf_counter()
    bar = tqdm(range(cfg.iterations), desc="coarse", disable=not progress, leave=False)
    for step in bar:
        if cfg.background == "random":
            background = torch.rand(3, generator=generator).to(views.rgb.device)
        else:
            background = torch.full((3,), 1.0 if cfg.background == "white" else 0.0, device=views.rgb.device)
        target = views.rgb * object_mask + background * (1 - object_mask)
        out = render_model(model, viewmats, Ks, W, H, config.backend, background)
        result.backend = out.backend
        terms = {
            "render": render_weight(cfg, step) * render_loss(out.rgb, target),
            "mask": cfg.mask_weight * mask_loss(out.alpha, views.masks),
        }
        if step >= cfg.feature_losses_start:
            if cfg.contrastive_weight > 0:
                cc = sum(
                    contrastive_loss(out.features[v], views.masks[v], cfg.contrastive_pixels, generator,
                                     cfg.include_background)
                    for v in range(views.count)
                )  # fmt: skip
                terms["contrastive"] = cfg.contrastive_weight * cc
            if cfg.sifr_weight > 0:
                nb = neighbours.get(model.means, cfg.sifr_neighbours, step)
                sample = torch.randperm(len(model), generator=generator)[: cfg.sifr_samples]
                terms["sifr"] = cfg.sifr_weight * cfg.sifr_length_unit**2 * sifr_from_model(
                    model.means, model.quats, model.scales, model.opacities, model.features, nb, sample,
                    cfg.sifr_metric_d,
                )  # fmt: skip
            if cfg.spatial_weight > 0:
                nb = neighbours.get(model.means, cfg.spatial_neighbours + 1, step)[:, 1:]
                terms["spatial"] = cfg.spatial_weight * spatial_similarity(
                    model.means, model.features, nb, cfg.spatial_samples, generator
                )
        if not isinstance(guidance, NoGuidance):
            terms["guidance"] = cfg.guidance_weight * guidance.loss(model, render_model, step)
        loss = check_finite(terms, "coarse", step)
        strategy.step_pre_backward(out)
        loss.backward()
        strategy.step_post_backward(model, optimizer, out, step, (W, H))
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        normalise_quats(model)
        log_step(result.history, step, cfg.iterations - 1, model, out.rgb, target, terms, bar)
    result.densify = strategy.history
    result.seconds = time.perf_counter() - start
    return model, result
