"""What the coarse and refinement loops share: the optimizer, one training step, the log, edits of the Gaussian set.

`TrainingLoop` runs the per-iteration bookkeeping both stages do in the same order: draw the background
and composite the target, then (after the stage has summed its loss terms) check them for NaN/inf,
backward (with the densification strategy's hooks around it in the coarse stage), Adam step, zero the
gradients, renormalise the quaternions and log every 10th iteration.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
from torch import Tensor
from tqdm import tqdm

from recon.config import ReconConfig
from recon.gaussians import GaussianModel
from recon.priors.base import Guidance, NoGuidance
from recon.rasterize import RenderOutput
from recon.render import render_model
from recon.views import Views


class ReconDiverged(RuntimeError):
    """A loss became NaN or inf; the message names the iteration and the term."""


class Adam:
    """torch.optim.Adam's update (no weight decay, no amsgrad) with the same param_groups / state layout.

    torch.optim's first optimizer of a process imports torch._dynamo, 2-3 s on two cores: a tenth of a
    fast reconstruction's budget. `edit_gaussians` works on either.
    """

    def __init__(self, groups: list[dict], betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.param_groups = [dict(g) for g in groups]
        self.betas, self.eps = betas, eps
        self.state: dict[Tensor, dict] = {}

    @torch.no_grad()
    def step(self) -> None:
        beta1, beta2 = self.betas
        for group in self.param_groups:
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state.get(p)
                if not state:
                    state = {"step": 0, "exp_avg": torch.zeros_like(p), "exp_avg_sq": torch.zeros_like(p)}
                    self.state[p] = state
                state["step"] += 1
                t, m, v = state["step"], state["exp_avg"], state["exp_avg_sq"]
                m.lerp_(p.grad, 1 - beta1)
                v.mul_(beta2).addcmul_(p.grad, p.grad, value=1 - beta2)
                denom = (v.sqrt() / math.sqrt(1 - beta2**t)).add_(self.eps)
                p.addcdiv_(m, denom, value=-group["lr"] / (1 - beta1**t))

    def zero_grad(self, set_to_none: bool = True) -> None:
        for group in self.param_groups:
            for p in group["params"]:
                p.grad = None


def make_optimizer(model: GaussianModel, config: ReconConfig) -> Adam:
    o = config.optim
    lrs = {
        "means": o.lr_means,
        "log_scales": o.lr_scales,
        "quats": o.lr_quats,
        "opacity_logits": o.lr_opacities,
        "color_logits": o.lr_colors,
        "features": o.lr_features,
    }
    return Adam([{"params": [model.params[k]], "lr": lr, "name": k} for k, lr in lrs.items()], eps=1e-15)


def edit_gaussians(
    model: GaussianModel, optimizer: Adam | torch.optim.Optimizer, keep: Tensor, extra: dict[str, Tensor]
) -> None:
    """Keep Gaussians `keep` (bool [N]) and append `extra` rows; Adam moments follow (zeros for new rows)."""
    for group in optimizer.param_groups:
        name = group["name"]
        old = group["params"][0]
        new_data = torch.cat([old.detach()[keep], extra[name]]) if name in extra else old.detach()[keep]
        new = torch.nn.Parameter(new_data)
        state = optimizer.state.pop(old, None)
        if state:
            for key in ("exp_avg", "exp_avg_sq"):
                moment = state[key][keep]
                if name in extra:
                    moment = torch.cat([moment, torch.zeros_like(extra[name])])
                state[key] = moment
            optimizer.state[new] = state
        group["params"] = [new]
        model.params[name] = new


def check_finite(terms: dict[str, Tensor], stage: str, step: int) -> Tensor:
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
class Plateau:
    """Stop a stage when its loss stops falling: from `min_iterations` on, once the mean loss of the last
    `window` iterations is less than `tolerance` (relative) below the mean of the `window` before them.
    window 0: never (the stage runs all its iterations)."""

    window: int = 0
    tolerance: float = 0.01
    min_iterations: int = 0

    def reached(self, losses: list[float], step: int) -> bool:
        if self.window <= 0 or step + 1 < max(self.min_iterations, 2 * self.window):
            return False
        recent = sum(losses[-self.window :]) / self.window
        before = sum(losses[-2 * self.window : -self.window]) / self.window
        return recent > (1.0 - self.tolerance) * before


class TrainingLoop:
    """The iterations of one stage over `views`; `stage` names it in the progress bar and in ReconDiverged.

    for step in loop:
        background, target = loop.target()
        out = render(...); terms = {...}
        loop.add_guidance(terms, guidance, weight, model, step)
        loop.step(step, model, optimizer, terms, out, target)
    """

    def __init__(
        self,
        stage: str,
        desc: str,
        views: Views,
        iterations: int,
        background: str,
        generator: torch.Generator,
        progress: bool = True,
        plateau: Plateau | None = None,
    ) -> None:
        self.stage, self.views, self.iterations = stage, views, iterations
        self.background, self.generator = background, generator
        self._object_masks: dict[int, Tensor] = {}
        self.history: list[dict] = []
        self.bar = tqdm(range(iterations), desc=desc, disable=not progress, leave=False)
        self.plateau = plateau if plateau is not None and plateau.window > 0 else None
        self.losses: list[float] = []
        self.ran = 0  # iterations done (fewer than `iterations` when the loss reached a plateau)
        self.stopped = False

    def __iter__(self) -> Iterator[int]:
        for step in self.bar:
            yield step
            self.ran = step + 1
            if self.stopped:
                self.bar.close()
                return

    def target(self, views: Views | None = None) -> tuple[Tensor, Tensor]:
        """This iteration's background colour (random per iteration, black or white) and the input views (the
        loop's, or `views`: the same views at another resolution) over it."""
        views = self.views if views is None else views
        if id(views) not in self._object_masks:
            self._object_masks[id(views)] = (views.masks > 0).float()[..., None]
        object_mask = self._object_masks[id(views)]
        device = views.rgb.device
        if self.background == "random":
            background = torch.rand(3, generator=self.generator).to(device)
        else:
            background = torch.full((3,), 1.0 if self.background == "white" else 0.0, device=device)
        return background, views.rgb * object_mask + background * (1 - object_mask)

    @staticmethod
    def add_guidance(
        terms: dict[str, Tensor], guidance: Guidance, weight: float, model: GaussianModel, step: int
    ) -> None:
        """terms["guidance"] = weight x the scene prior's loss on `render_model` renders, unless there is no prior."""
        if not isinstance(guidance, NoGuidance):
            terms["guidance"] = weight * guidance.loss(model, render_model, step)

    def step(
        self,
        step: int,
        model: GaussianModel,
        optimizer: Adam,
        terms: dict[str, Tensor],
        out: RenderOutput,
        target: Tensor,
        strategy=None,
        size: tuple[int, int] | None = None,
    ) -> None:
        """Check, backward (densification hooks around it when `strategy` is given), Adam step, log.

        size: (width, height) of the render `out` when it is not the loop's views' (coarse to fine)."""
        loss = check_finite(terms, self.stage, step)
        if strategy is not None:
            strategy.step_pre_backward(out)
        loss.backward()
        if strategy is not None:
            strategy.step_post_backward(model, optimizer, out, step, size or self.views.size)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        normalise_quats(model)
        self.losses.append(float(loss.detach()))
        self.stopped = self.plateau is not None and self.plateau.reached(self.losses, step)
        last = step if self.stopped else self.iterations - 1
        log_step(self.history, step, last, model, out.rgb, target, terms, self.bar)
