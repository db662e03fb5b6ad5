"""SIFR's closed form against autograd through the density and feature fields; contrastive loss."""

from __future__ import annotations

import pytest
import torch
import torch.nn.functional as F

from recon.losses import contrastive_loss, inverse_covariances, sifr

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant


def _fields(x, means, inv_cov, opac, feats):
    d = x[None] - means
    w = opac * torch.exp(-0.5 * torch.einsum("ki,kij,kj->k", d, inv_cov, d))
    return F.normalize((w[:, None] * feats).sum(0), dim=0), w.sum()


def test_sifr_closed_form_matches_autograd():
    g = torch.Generator().manual_seed(0)
    n, D, dmetric = 12, 5, 100.0
    dt = torch.float64
    means = torch.rand(n, 3, generator=g, dtype=dt) * 0.05
    quats = torch.randn(n, 4, generator=g, dtype=dt)
    scales = torch.rand(n, 3, generator=g, dtype=dt) * 0.02 + 0.01
    opac = torch.rand(n, generator=g, dtype=dt) * 0.9 + 0.1
    feats = F.normalize(torch.randn(n, D, generator=g, dtype=dt), dim=-1)
    inv_cov = inverse_covariances(quats, scales)
    closed = sifr(
        means,
        means[None].expand(n, n, 3),
        inv_cov[None].expand(n, n, 3, 3),
        opac[None].expand(n, n),
        feats[None].expand(n, n, D),
        dmetric,
    )
    for i in range(n):
        x = means[i]
        J = torch.autograd.functional.jacobian(lambda y: _fields(y, means, inv_cov, opac, feats)[0], x)  # [D, 3]
        grad_rho = torch.autograd.functional.jacobian(lambda y: _fields(y, means, inv_cov, opac, feats)[1], x)
        normal = grad_rho / grad_rho.norm()
        # G = R diag(d, 1, 1) R^T with R's first column the normal.
        basis = torch.linalg.qr(torch.stack([normal, torch.randn(3, dtype=dt), torch.randn(3, dtype=dt)], 1))[0]
        basis[:, 0] = normal
        G = basis @ torch.diag(torch.tensor([dmetric, 1.0, 1.0], dtype=dt)) @ basis.T
        expected = torch.trace(J.T @ J @ torch.linalg.inv(G))
        torch.testing.assert_close(closed[i], expected, rtol=1e-8, atol=1e-10)


def test_sifr_gradient_reaches_features():
    g = torch.Generator().manual_seed(1)
    n = 6
    means = torch.rand(n, 3, generator=g) * 0.03
    feats = F.normalize(torch.randn(n, 4, generator=g), dim=-1).requires_grad_()
    inv_cov = inverse_covariances(torch.randn(n, 4, generator=g), torch.full((n, 3), 0.02))
    value = sifr(
        means,
        means[None].expand(n, n, 3),
        inv_cov[None].expand(n, n, 3, 3),
        torch.full((n, n), 0.5),
        feats[None].expand(n, n, 4),
    ).sum()
    value.backward()
    assert value > 0 and feats.grad.abs().max() > 0
    # Equal features make the field constant: SIFR is zero.
    same = F.normalize(torch.ones(n, 4), dim=-1)
    zero = sifr(
        means,
        means[None].expand(n, n, 3),
        inv_cov[None].expand(n, n, 3, 3),
        torch.full((n, n), 0.5),
        same[None].expand(n, n, 4),
    )
    assert zero.abs().max() < 1e-6


def test_contrastive_loss_prefers_separated_features():
    mask = torch.zeros(8, 8, dtype=torch.long)
    mask[:, 4:] = 1
    good = torch.zeros(8, 8, 3)
    good[..., 0] = (mask == 0).float()
    good[..., 1] = (mask == 1).float()
    mixed = good + 0.8 * torch.randn(8, 8, 3, generator=torch.Generator().manual_seed(0))
    assert contrastive_loss(good, mask, 0) < contrastive_loss(mixed, mask, 0)
    assert contrastive_loss(good, torch.zeros(8, 8, dtype=torch.long), 0) == 0
