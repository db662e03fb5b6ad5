"""Pure-PyTorch rasterizer: the slow, simple reference that the compiled kernel is tested against.

Same conventions as `csrc/gaussian_raster.cpp` (see its header): pixel centres at +0.5, conic
power clamp at -10, alpha in [1/255, 0.99], termination before transmittance drops under 1e-4,
screen radius exact for the 1/255 cutoff. `composite_dense` is the naive reference (every
Gaussian against every pixel, depth-sorted); `composite_tiles` applies it tile by tile.
"""

from __future__ import annotations

import torch
from torch import Tensor

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.99
TRANSMITTANCE_MIN = 1e-4
POWER_MIN = -10.0


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """[N,4] xyzw (any norm) -> [N,3,3]."""
    q = quats / quats.norm(dim=-1, keepdim=True)
    x, y, z, w = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def covariances(quats: Tensor, scales: Tensor) -> Tensor:
    """World-frame 3D covariances R S S R^T: [N,3,3]."""
    M = quat_to_rotmat(quats) * scales[:, None, :]
    return M @ M.transpose(-1, -2)


def project(
    means: Tensor,  # [N, 3]
    quats: Tensor,  # [N, 4] xyzw
    scales: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    viewmat: Tensor,  # [4, 4] world-to-camera
    K: Tensor,  # [3, 3]
    width: int,
    height: int,
    near: float,
    eps2d: float,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """EWA projection -> means2d [N,2], conics [N,3] (a, b, c), depths [N], radii [N] (0 = culled)."""
    R, t = viewmat[:3, :3], viewmat[:3, 3]
    p = means @ R.T + t
    x, y, z = p.unbind(-1)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    zero = torch.zeros_like(z)
    J = torch.stack([fx / z, zero, -fx * x / z**2, zero, fy / z, -fy * y / z**2], -1).reshape(-1, 2, 3)
    cov_cam = R @ covariances(quats, scales) @ R.T
    cov2d = J @ cov_cam @ J.transpose(-1, -2)
    a = cov2d[:, 0, 0] + eps2d
    b = cov2d[:, 0, 1]
    c = cov2d[:, 1, 1] + eps2d
    det = a * c - b * b
    means2d = torch.stack([fx * x / z + cx, fy * y / z + cy], -1)
    conics = torch.stack([c / det, -b / det, a / det], -1)
    with torch.no_grad():
        mid = 0.5 * (a + c)
        lam = mid + torch.sqrt(torch.clamp(mid * mid - det, min=0.1))
        extent = torch.sqrt(2 * torch.log(torch.clamp(opacities / ALPHA_MIN, min=1.0)))
        r = torch.ceil(extent * torch.sqrt(lam))
        u, v = means2d.unbind(-1)
        ok = (z >= near) & (opacities >= ALPHA_MIN) & (det > 0)
        ok &= (u + r >= 0) & (u - r <= width) & (v + r >= 0) & (v - r <= height)
        radii = torch.where(ok, r, torch.zeros_like(r)).to(torch.int32)
    keep = (radii > 0)[:, None]
    means2d = torch.where(keep, means2d, torch.zeros_like(means2d))
    conics = torch.where(keep, conics, torch.zeros_like(conics))
    return means2d, conics, z, radii


def composite_dense(
    pixels: Tensor,  # [P, 2] pixel centres
    means2d: Tensor,  # [n, 2], depth-sorted front to back
    conics: Tensor,  # [n, 3]
    opacities: Tensor,  # [n]
    values: Tensor,  # [n, C]
) -> tuple[Tensor, Tensor]:
    """Every Gaussian against every pixel -> accumulated values [P,C], final transmittance [P]."""
    if means2d.shape[0] == 0:
        return values.new_zeros(pixels.shape[0], values.shape[1]), values.new_ones(pixels.shape[0])
    d = means2d[None] - pixels[:, None]  # [P, n, 2]
    dx, dy = d[..., 0], d[..., 1]
    power = -0.5 * (conics[:, 0] * dx**2 + conics[:, 2] * dy**2) - conics[:, 1] * dx * dy
    gauss = torch.exp(power.clamp(min=POWER_MIN))
    alpha = torch.clamp(opacities * gauss, max=ALPHA_MAX)
    valid = (power <= 0) & (power >= POWER_MIN) & (alpha >= ALPHA_MIN)
    alpha = torch.where(valid, alpha, torch.zeros_like(alpha))
    keep = torch.cumprod(1 - alpha, dim=1) >= TRANSMITTANCE_MIN
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    transmittance = torch.cumprod(1 - alpha, dim=1)
    before = torch.cat([torch.ones_like(transmittance[:, :1]), transmittance[:, :-1]], dim=1)
    acc = (alpha * before) @ values
    return acc, transmittance[:, -1]


def pixel_centres(x0: int, y0: int, x1: int, y1: int, like: Tensor) -> Tensor:
    ys, xs = torch.meshgrid(
        torch.arange(y0, y1, dtype=like.dtype) + 0.5, torch.arange(x0, x1, dtype=like.dtype) + 0.5, indexing="ij"
    )
    return torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)


def composite_tiles(
    means2d: Tensor,  # [N, 2]
    conics: Tensor,  # [N, 3]
    opacities: Tensor,  # [N]
    values: Tensor,  # [N, C]
    depths: Tensor,  # [N]
    radii: Tensor,  # [N]
    width: int,
    height: int,
    tile_size: int = 16,
) -> tuple[Tensor, Tensor]:
    """Tile-by-tile compositing with autograd -> accumulated values [H,W,C], transmittance [H,W]."""
    C = values.shape[1]
    rows_out: list[Tensor] = []
    rows_T: list[Tensor] = []
    r = radii.to(means2d.dtype)
    u, v = means2d[:, 0].detach(), means2d[:, 1].detach()
    alive = radii > 0
    for y0 in range(0, height, tile_size):
        y1 = min(height, y0 + tile_size)
        tiles_out, tiles_T = [], []
        for x0 in range(0, width, tile_size):
            x1 = min(width, x0 + tile_size)
            # Gaussians whose radius box reaches a pixel centre of this tile.
            hit = alive & (u + r >= x0 + 0.5) & (u - r <= x1 - 0.5) & (v + r >= y0 + 0.5) & (v - r <= y1 - 0.5)
            idx = torch.nonzero(hit).squeeze(1)
            idx = idx[torch.argsort(depths.detach()[idx], stable=True)]
            acc, T = composite_dense(
                pixel_centres(x0, y0, x1, y1, values), means2d[idx], conics[idx], opacities[idx], values[idx]
            )
            tiles_out.append(acc.reshape(y1 - y0, x1 - x0, C))
            tiles_T.append(T.reshape(y1 - y0, x1 - x0))
        rows_out.append(torch.cat(tiles_out, dim=1))
        rows_T.append(torch.cat(tiles_T, dim=1))
    return torch.cat(rows_out, dim=0), torch.cat(rows_T, dim=0)


def composite_full(
    means2d: Tensor,
    conics: Tensor,
    opacities: Tensor,
    values: Tensor,
    depths: Tensor,
    radii: Tensor,
    width: int,
    height: int,
) -> tuple[Tensor, Tensor]:
    """The naive dense reference over the whole image -> [H,W,C], [H,W]."""
    idx = torch.nonzero(radii > 0).squeeze(1)
    idx = idx[torch.argsort(depths.detach()[idx], stable=True)]
    acc, T = composite_dense(
        pixel_centres(0, 0, width, height, values), means2d[idx], conics[idx], opacities[idx], values[idx]
    )
    return acc.reshape(height, width, -1), T.reshape(height, width)
