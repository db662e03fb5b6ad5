"""Rendering a GaussianModel: the training render (features with geometry detached) and instance-id images.

Sits between the rasterizer (`recon.rasterize`, tensors in) and the stages, the priors, the pipeline and
the figures, which all render models through it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import torch

from recon.gaussians import GaussianModel
from recon.rasterize import RenderOutput, rasterize


def render_model(
    model: GaussianModel, viewmats, Ks, width: int, height: int, backend: str, background=None, features=True
) -> RenderOutput:
    """Render the model's Gaussians (features with geometry detached, as the paper's feature losses need)."""
    return rasterize(
        model.means,
        model.quats,
        model.scales,
        model.opacities,
        model.colors,
        viewmats,
        Ks,
        width,
        height,
        features=model.features if features else None,
        background=background,
        backend=backend,
        detach_feature_geometry=True,
    )


class HasGaussians(Protocol):
    """What `render_instance_masks` reads of an instance (`recon.ReconInstance` is one)."""

    id: int
    gaussians: GaussianModel


@torch.no_grad()
def render_instance_masks(
    instances: Sequence[HasGaussians], Ks, viewmats, width: int, height: int, backend: str, alpha_threshold: float = 0.5
) -> torch.Tensor:
    """Instance-id images [V,H,W]: per pixel the nearest instance whose alpha exceeds the threshold."""
    V = viewmats.shape[0]
    best = torch.full((V, height, width), float("inf"))
    ids = torch.zeros((V, height, width), dtype=torch.long)
    for inst in instances:
        if len(inst.gaussians) == 0:
            continue
        out = render_model(inst.gaussians, viewmats, Ks, width, height, backend, features=False)
        hit = (out.alpha > alpha_threshold) & (out.depth < best)
        best = torch.where(hit, out.depth, best)
        ids = torch.where(hit, torch.full_like(ids, inst.id), ids)
    return ids
