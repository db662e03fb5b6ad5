"""Losses of the coarse stage: render, mask, contrastive (CGC/InfoNCE), SIFR, spatial similarity.

The contrastive loss, SIFR and the spatial regulariser take features only (geometry detached by
the caller or here): the paper restricts their gradients to the Gaussian features.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from recon.rasterize.torch_backend import quat_to_rotmat


def render_loss(rgb: Tensor, target: Tensor) -> Tensor:
    """Mean squared RGB error over the input views: rgb, target [V,H,W,3]."""
    return F.mse_loss(rgb, target)


def mask_loss(alpha: Tensor, masks: Tensor) -> Tensor:
    """Alpha against the union of instance masks (1 on objects, 0 on background): [V,H,W]."""
    return F.mse_loss(alpha, (masks > 0).to(alpha.dtype))


def adaptive_temperature(features: Tensor, mean: Tensor) -> Tensor:
    """CGC's per-mask temperature psi = clip(10 sum ||f - fbar|| / (n log(n + 100)), 0.1, 1), detached."""
    n = features.shape[0]
    spread = (features - mean).norm(dim=-1).sum()
    return (10.0 * spread / (n * math.log(n + 100.0))).clamp(0.1, 1.0).detach()


def contrastive_loss(
    feature_image: Tensor,  # [H, W, D] rendered features (normalised here)
    mask: Tensor,  # [H, W] ids, 0 = background
    samples: int,
    generator: torch.Generator | None = None,
    include_background: bool = True,
) -> Tensor:
    """InfoNCE of pixel features against the mask-mean features (Appendix B), on sampled pixels."""
    f = F.normalize(feature_image.reshape(-1, feature_image.shape[-1]), dim=-1)
    ids = mask.reshape(-1)
    classes = torch.unique(ids)
    if not include_background:
        classes = classes[classes != 0]
    if len(classes) < 2:
        return f.sum() * 0.0
    # Per-class mean features and CGC temperatures, all classes at once (index_add over the class of each pixel;
    # the same sums as a loop over the classes' pixels).
    keep = torch.isin(ids, classes)
    pool = torch.nonzero(keep).squeeze(1)
    cls = torch.searchsorted(classes, ids[pool])  # [P] class index of every pixel in a class
    fk = f[pool]
    counts = torch.bincount(cls, minlength=len(classes)).to(f.dtype)  # [K]
    means_t = F.normalize(f.new_zeros(len(classes), f.shape[1]).index_add(0, cls, fk) / counts[:, None], dim=-1)
    with torch.no_grad():  # the temperatures are constants of the loss
        spread = f.new_zeros(len(classes)).index_add(0, cls, (fk - means_t[cls]).norm(dim=-1))
    temps_t = (10.0 * spread / (counts * torch.log(counts + 100.0))).clamp(0.1, 1.0).detach()  # adaptive_temperature
    if samples and len(pool) > samples:
        pool = pool[torch.randperm(len(pool), generator=generator)[:samples]]
    target = torch.searchsorted(classes, ids[pool])
    logits = (f[pool] @ means_t.T) / temps_t  # [P, K]
    return F.cross_entropy(logits, target)


def inverse_covariances(quats: Tensor, scales: Tensor) -> Tensor:
    """Sigma^-1 = R diag(1/s^2) R^T: [N,3,3]."""
    R = quat_to_rotmat(quats)
    return (R / scales[:, None, :] ** 2) @ R.transpose(-1, -2)


def sifr(
    centres: Tensor,  # [M, 3] points x at which SIFR is evaluated (Gaussian means)
    neighbour_means: Tensor,  # [M, k, 3]
    neighbour_inv_cov: Tensor,  # [M, k, 3, 3]
    neighbour_opacity: Tensor,  # [M, k]
    neighbour_features: Tensor,  # [M, k, D] unit features f_j (the only input with a gradient)
    metric_d: float = 100.0,
) -> Tensor:
    """Closed-form SIFR terms Tr(J^T J G^-1) at each centre -> [M].

    F*(x) = sum_j w_j f_j, w_j = sigma_j exp(-0.5 d^T Sigma_j^-1 d), d = x - mu_j (the paper's
    exp(+1/2 ...) is a sign typo); F = F*/|F*|; J = dF/dx = (I - F F^T) dF*/dx / |F*|;
    normal n = grad rho / |grad rho|; G^-1 = I - (1 - 1/d) n n^T, so the trace is
    ||J||_F^2 - (1 - 1/d) ||J n||^2.
    """
    d = centres[:, None, :] - neighbour_means  # [M, k, 3]
    m = (neighbour_inv_cov @ d[..., None])[..., 0]  # Sigma^-1 d: [M, k, 3]
    w = neighbour_opacity * torch.exp((-0.5 * (d * m).sum(-1)).clamp(min=-30.0))  # [M, k]
    field = (w[..., None] * neighbour_features).sum(1)  # F*: [M, D]
    dfield = -torch.einsum("mk,mkd,mki->mdi", w, neighbour_features, m)  # dF*/dx: [M, D, 3]
    grad_rho = -(w[..., None] * m).sum(1)  # [M, 3]
    norm = field.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    unit = field / norm
    J = (dfield - unit[..., None] * torch.einsum("md,mdi->mi", unit, dfield)[:, None, :]) / norm[..., None]
    n = grad_rho / grad_rho.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    Jn = torch.einsum("mdi,mi->md", J, n)
    return (J**2).sum((1, 2)) - (1.0 - 1.0 / metric_d) * (Jn**2).sum(-1)


def sifr_from_model(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4]
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    features: Tensor,  # [N, D] unit
    neighbours: Tensor,  # [N, k] indices (each row includes the Gaussian itself)
    sample: Tensor,  # [M] indices of the centres to evaluate
    metric_d: float,
) -> Tensor:
    """Mean SIFR over the sampled centres; gradients reach the features only."""
    nb = neighbours[sample]  # [M, k]
    inv_cov = inverse_covariances(quats.detach()[nb.reshape(-1)], scales.detach()[nb.reshape(-1)])
    return sifr(
        means.detach()[sample],
        means.detach()[nb],
        inv_cov.reshape(*nb.shape, 3, 3),
        opacities.detach()[nb],
        features[nb],
        metric_d,
    ).mean()


def spatial_similarity(
    means: Tensor,  # [N, 3]
    features: Tensor,  # [N, D] unit
    neighbours: Tensor,  # [N, k] nearest indices (excluding self)
    samples: int,
    generator: torch.Generator | None = None,
) -> Tensor:
    """CGC's spatial regulariser: pull features of the nearest Gaussians together, push the farthest apart."""
    n = means.shape[0]
    idx = torch.randperm(n, generator=generator)[: min(samples, n)]
    near = features[neighbours[idx]]  # [M, k, D]
    pull = (1.0 - (features[idx, None, :] * near).sum(-1)).mean()
    cand = torch.randperm(n, generator=generator)[: min(4 * samples, n)]
    dist = torch.cdist(means.detach()[idx], means.detach()[cand])  # [M, C]
    far = cand[dist.topk(neighbours.shape[1], dim=1).indices]  # [M, k]
    push = F.relu((features[idx, None, :] * features[far]).sum(-1)).mean()
    return pull + push
