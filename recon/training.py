"""What the coarse and refinement loops share: the optimizer, one training step, the log, edits of the Gaussian set.

`TrainingLoop` runs the per-iteration bookkeeping both stages do in the same order: draw the background
and composite the target, then (after the stage has summed its loss terms) check them for NaN/inf,
backward (with the densification strategy's hooks around it in the coarse stage), Adam step, zero the
gradients, renormalise the quaternions and log every 10th iteration.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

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


def make_optimizer(model: GaussianModel, config: ReconConfig) -> torch.optim.Adam:
    o = config.optim
    lrs = {
        "means": o.lr_means, "log_scales": o.lr_scales, "quats": o.lr_quats,
        "opacity_logits": o.lr_opacities, "color_logits": o.lr_colors, "features": o.lr_features,
    }  # fmt: skip
    return torch.optim.Adam([{"params": [model.params[k]], "lr": lr, "name": k} for k, lr in lrs.items()], eps=1e-15)


def edit_gaussians(model: GaussianModel, optimizer: torch.optim.Optimizer, keep: Tensor, extra: dict[str, Tensor]):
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


class TrainingLoop:
    """The iterations of one stage over `views`; `stage` names it in the progress bar and in ReconDiverged.

    for step in loop:
        background, target = loop.target()
        out = render(...); terms = {...}
        loop.add_guidance(terms, guidance, weight, model, step)
        loop.step(step, model, optimizer, terms, out, target)
    """

    def __init__(self, stage: str, desc: str, views: Views, iterations: int, background: str,
                 generator: torch.Generator, progress: bool = True) -> None:  # fmt: skip
        self.stage, self.views, self.iterations = stage, views, iterations
        self.background, self.generator = background, generator
        self.object_mask = (views.masks > 0).float()[..., None]
        self.history: list[dict] = []
        self.bar = tqdm(range(iterations), desc=desc, disable=not progress, leave=False)

    def __iter__(self) -> Iterator[int]:
        return iter(self.bar)

    def target(self) -> tuple[Tensor, Tensor]:
        """This iteration's background colour (random per iteration, black or white) and the input views over it."""
        device = self.views.rgb.device
        if self.background == "random":
            background = torch.rand(3, generator=self.generator).to(device)
        else:
            background = torch.full((3,), 1.0 if self.background == "white" else 0.0, device=device)
        return background, self.views.rgb * self.object_mask + background * (1 - self.object_mask)

    @staticmethod
    def add_guidance(terms: dict[str, Tensor], guidance: Guidance, weight: float, model: GaussianModel,
                     step: int) -> None:  # fmt: skip
        """terms["guidance"] = weight x the scene prior's loss on `render_model` renders, unless there is no prior."""
        if not isinstance(guidance, NoGuidance):
            terms["guidance"] = weight * guidance.loss(model, render_model, step)

    def step(self, step: int, model: GaussianModel, optimizer: torch.optim.Optimizer, terms: dict[str, Tensor],
             out: RenderOutput, target: Tensor, strategy=None) -> None:  # fmt: skip
        """Check, backward (densification hooks around it when `strategy` is given), Adam step, log."""
        loss = check_finite(terms, self.stage, step)
        if strategy is not None:
            strategy.step_pre_backward(out)
        loss.backward()
        if strategy is not None:
            strategy.step_post_backward(model, optimizer, out, step, self.views.size)
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        normalise_quats(model)
        log_step(self.history, step, self.iterations - 1, model, out.rgb, target, terms, self.bar)
