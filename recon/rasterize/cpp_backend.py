"""Autograd wrappers around the compiled C++/OpenMP kernel (see csrc/gaussian_raster.cpp)."""

from __future__ import annotations

from types import ModuleType

import torch
from torch import Tensor


class _Project(torch.autograd.Function):
    @staticmethod
    def forward(ctx, ext, means, quats, scales, opacities, viewmat, K, width, height, near, eps2d):
        means2d, conics, depths, radii = ext.project_forward(
            means, quats, scales, opacities, viewmat, K, width, height, near, eps2d
        )
        ctx.ext, ctx.eps2d = ext, eps2d
        ctx.save_for_backward(means, quats, scales, viewmat, K, radii)
        ctx.mark_non_differentiable(radii)
        return means2d, conics, depths, radii

    @staticmethod
    def backward(ctx, v_means2d, v_conics, v_depths, _v_radii):
        means, quats, scales, viewmat, K, radii = ctx.saved_tensors
        v_means, v_quats, v_scales = ctx.ext.project_backward(
            means,
            quats,
            scales,
            viewmat,
            K,
            radii,
            v_means2d.contiguous(),
            v_conics.contiguous(),
            v_depths.contiguous(),
            ctx.eps2d,
        )
        return None, v_means, v_quats, v_scales, None, None, None, None, None, None, None


class _Composite(torch.autograd.Function):
    @staticmethod
    def forward(ctx, ext, means2d, conics, opacities, values, depths, radii, width, height, tile_size, geom_channels):
        out, final_T, n_contrib, offsets, ids = ext.composite_forward(
            means2d, conics, opacities, values, depths, radii, width, height, tile_size
        )
        ctx.ext, ctx.shape, ctx.geom_channels = ext, (width, height, tile_size), geom_channels
        ctx.save_for_backward(means2d, conics, opacities, values, offsets, ids, final_T, n_contrib)
        return out, final_T

    @staticmethod
    def backward(ctx, v_out, v_T):
        means2d, conics, opacities, values, offsets, ids, final_T, n_contrib = ctx.saved_tensors
        width, height, tile_size = ctx.shape
        v_means2d, v_conics, v_opac, v_values = ctx.ext.composite_backward(
            means2d,
            conics,
            opacities,
            values,
            offsets,
            ids,
            final_T,
            n_contrib,
            v_out.contiguous(),
            v_T.contiguous(),
            ctx.geom_channels,
            width,
            height,
            tile_size,
        )
        return None, v_means2d, v_conics, v_opac, v_values, None, None, None, None, None, None


def project(ext: ModuleType, means, quats, scales, opacities, viewmat, K, width, height, near, eps2d):
    args = [t.contiguous() for t in (means, quats, scales, opacities, viewmat, K)]
    return _Project.apply(ext, *args, int(width), int(height), float(near), float(eps2d))


def composite(
    ext: ModuleType, means2d, conics, opacities, values, depths, radii, width, height, tile_size, geom_channels=None
) -> tuple[Tensor, Tensor]:
    """geom_channels: only the first that many channels send gradients into means2d, conics, opacities."""
    return _Composite.apply(
        ext,
        means2d.contiguous(),
        conics.contiguous(),
        opacities.contiguous(),
        values.contiguous(),
        depths.detach().contiguous(),
        radii.contiguous(),
        int(width),
        int(height),
        int(tile_size),
        int(values.shape[1] if geom_channels is None else geom_channels),
    )
