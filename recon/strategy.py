"""Densification and pruning as a strategy object (gsplat style), with Adam state kept in step."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import Tensor

from recon.gaussians import PARAM_NAMES, GaussianModel
from recon.rasterize import RenderOutput
from recon.training import edit_gaussians
from recon.views import Workspace


@dataclass
class DensifyStrategy:
    """Clone small / split large Gaussians with a high screen-space gradient; prune faint, huge or stray ones."""

    config: object  # StrategyConfig
    workspace: Workspace
    grad_sum: Tensor | None = None
    grad_count: Tensor | None = None
    history: list[dict] = field(default_factory=list)

    def step_pre_backward(self, out: RenderOutput) -> None:
        for m in out.means2d:
            if m.requires_grad:
                m.retain_grad()

    def step_post_backward(self, model: GaussianModel, optimizer, out: RenderOutput, step: int, size: tuple) -> None:
        cfg = self.config
        if step >= cfg.densify_stop:
            return
        n = len(model)
        if self.grad_sum is None or self.grad_sum.shape[0] != n:
            self.grad_sum = torch.zeros(n, device=model.means.device)
            self.grad_count = torch.zeros(n, device=model.means.device)
        W, H = size
        grads = [m.grad for m in out.means2d if m.grad is not None]
        # One [N,2] gradient per camera (cpp/torch backends), or one [V,N,2] tensor (gsplat).
        per_view = torch.cat([g[None] if g.dim() == 2 else g for g in grads]) if grads else torch.zeros(0, n, 2)
        for v in range(per_view.shape[0]):
            g = per_view[v].detach() * torch.tensor([W / 2.0, H / 2.0], device=per_view.device)  # px -> NDC units
            visible = out.radii[v] > 0
            self.grad_sum += torch.where(visible, g.norm(dim=-1), torch.zeros_like(self.grad_sum))
            self.grad_count += visible.float()
        if step >= cfg.densify_start and step % cfg.densify_every == 0 and step > 0:
            self.densify(model, optimizer, step)

    @torch.no_grad()
    def densify(self, model: GaussianModel, optimizer, step: int) -> None:
        cfg = self.config
        extent = self.workspace.extent
        avg = self.grad_sum / self.grad_count.clamp(min=1)
        scales = model.scales.max(dim=1).values
        high = avg > cfg.grad_threshold
        room = max(0, cfg.max_gaussians - len(model))
        clone = high & (scales <= cfg.clone_scale * extent)
        split = high & (scales > cfg.clone_scale * extent)
        if clone.sum() + split.sum() > room:  # keep the highest gradients within the cap
            order = torch.argsort(avg * high, descending=True)[: room // 2]
            chosen = torch.zeros_like(high)
            chosen[order] = True
            clone &= chosen
            split &= chosen
        p = {k: model.params[k].detach() for k in PARAM_NAMES}
        extra = {k: [p[k][clone]] for k in PARAM_NAMES}
        if split.any():
            # Two children sampled inside the parent, scales shrunk by 1.6 (3DGS).
            from recon.rasterize.torch_backend import quat_to_rotmat

            R = quat_to_rotmat(p["quats"][split])
            s = torch.exp(p["log_scales"][split])
            for _ in range(2):
                offset = (R @ (torch.randn_like(s) * s)[..., None])[..., 0]
                extra["means"].append(p["means"][split] + offset)
                extra["log_scales"].append(p["log_scales"][split] - math.log(1.6))
                for k in ("quats", "opacity_logits", "color_logits", "features"):
                    extra[k].append(p[k][split])
        extra_t = {k: torch.cat(v) for k, v in extra.items()}
        n_before = len(model)
        keep = ~split
        keep &= model.opacities > cfg.prune_opacity
        keep &= scales < cfg.prune_scale * extent
        if cfg.prune_outside_workspace:
            lower = torch.as_tensor(self.workspace.lower, dtype=p["means"].dtype, device=p["means"].device)
            upper = torch.as_tensor(self.workspace.upper, dtype=p["means"].dtype, device=p["means"].device)
            keep &= ((p["means"] >= lower) & (p["means"] <= upper)).all(dim=1)
        edit_gaussians(model, optimizer, keep, extra_t)
        self.history.append(
            {
                "step": step,
                "before": n_before,
                "cloned": int(clone.sum()),
                "split": int(split.sum()),
                "pruned": int((~keep).sum() - split.sum()),
                "after": len(model),
            }
        )
        self.grad_sum = None
        self.grad_count = None
