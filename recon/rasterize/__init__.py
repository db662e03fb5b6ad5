"""Differentiable Gaussian rasterization: one functional API, three backends.

`rasterize(...)` takes Gaussians and a batch of cameras and returns RGB, expected depth, alpha
and a D-dim feature image per camera. Backends:
- `cpp`: compiled C++/OpenMP tile rasterizer with an analytic backward (built on first use and
  cached, see `_cpp.py`); the default on a CPU.
- `torch`: pure PyTorch with autograd, slow and simple; the tests' reference and the fallback
  (with a warning) when no compiler works.
- `gsplat`: gsplat's CUDA rasterizer, used for CUDA tensors when gsplat is installed (extra `gpu`).
The backend that ran is returned in `RenderOutput.backend`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch
from torch import Tensor

from recon.rasterize import _cpp, cpp_backend, torch_backend

BACKENDS = ("auto", "cpp", "torch", "gsplat")


@dataclass
class RenderOutput:
    """What `rasterize` returns for V cameras."""

    rgb: Tensor  # [V, H, W, 3], composited over the background
    depth: Tensor  # [V, H, W] expected depth (accumulated depth / alpha; 0 where alpha < 1e-6)
    alpha: Tensor  # [V, H, W]
    features: Tensor | None  # [V, H, W, D] accumulated (not normalised) features
    means2d: list[Tensor]  # V x [N, 2] screen positions (retain_grad for densification)
    radii: Tensor  # [V, N] screen radii in pixels, 0 where culled
    backend: str


def resolve_backend(backend: str, device: torch.device) -> str:
    """The backend `backend` means on `device`: auto -> gsplat on CUDA, else cpp, else torch."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown rasterizer backend {backend!r}; choose one of {BACKENDS}")
    if backend == "gsplat" or (backend == "auto" and device.type == "cuda"):
        try:
            import gsplat  # noqa: F401
        except ImportError as error:
            if backend == "gsplat":
                raise RuntimeError("backend 'gsplat' needs CUDA and the gsplat package (extra `gpu`)") from error
        else:
            if device.type != "cuda":
                raise RuntimeError("backend 'gsplat' needs CUDA tensors")
            return "gsplat"
    if device.type != "cpu":
        return "torch"
    if backend in ("auto", "cpp"):
        if _cpp.load() is not None:
            return "cpp"
        if backend == "cpp":
            raise RuntimeError("backend 'cpp' requested but the C++ extension could not be built (see the warning)")
        warnings.warn("rasterizer: using the slow pure-PyTorch backend", RuntimeWarning, stacklevel=3)
    return "torch"


def _check(name: str, t: Tensor, shape: tuple) -> None:
    if t.dim() != len(shape) or any(s is not None and t.shape[i] != s for i, s in enumerate(shape)):
        raise ValueError(
            f"{name} must have shape {tuple('*' if s is None else s for s in shape)}, got {tuple(t.shape)}"
        )


def rasterize(
    means: Tensor,  # [N, 3] world
    quats: Tensor,  # [N, 4] xyzw, any norm
    scales: Tensor,  # [N, 3] standard deviations (metres)
    opacities: Tensor,  # [N] in (0, 1)
    colors: Tensor,  # [N, 3]
    viewmats: Tensor | None,  # [V, 4, 4] world-to-camera (OpenCV); or None and give cam2worlds
    Ks: Tensor,  # [V, 3, 3]
    width: int,
    height: int,
    features: Tensor | None = None,  # [N, D]
    cam2worlds: Tensor | None = None,  # [V, 4, 4] camera-to-world, instead of viewmats
    background: Tensor | None = None,  # [3] colour behind the Gaussians (default black)
    backend: str = "auto",
    near: float = 0.01,
    eps2d: float = 0.3,
    tile_size: int = 16,
    detach_feature_geometry: bool = False,
) -> RenderOutput:
    """Render N Gaussians into V cameras (front-to-back alpha compositing of colour, depth, features).

    detach_feature_geometry: losses on the feature image then reach only the features, not the
    means, shapes or opacities (the paper's rule for its contrastive loss and SIFR).
    """
    viewmats = _checked_viewmats(
        means, quats, scales, opacities, colors, viewmats, Ks, width, height, features, cam2worlds
    )
    name = resolve_backend(backend, means.device)
    if background is None:
        background = means.new_zeros(3)
    if name == "gsplat":
        return _rasterize_gsplat(
            means,
            quats,
            scales,
            opacities,
            colors,
            viewmats,
            Ks,
            width,
            height,
            features,
            background,
            near,
            eps2d,
            detach_feature_geometry,
        )
    ext = _cpp.load() if name == "cpp" else None
    values = colors if features is None else torch.cat([colors, features], dim=1)
    # Channels composited per Gaussian: RGB, camera depth, then the features; with detach_feature_geometry only the
    # first `geom` (RGB and depth) carry gradients to the geometry.
    geom = 4 if (detach_feature_geometry and features is not None) else values.shape[1] + 1
    rgbs, depths, alphas, feats, means2d_all, radii_all = [], [], [], [], [], []
    for v in range(viewmats.shape[0]):
        means2d, conics, z, radii = _project(
            name, ext, means, quats, scales, opacities, viewmats[v], Ks[v], width, height, near, eps2d
        )
        chans = torch.cat([values[:, :3], z[:, None], values[:, 3:]], dim=1)
        acc, T = _composite(name, ext, means2d, conics, opacities, chans, z, radii, width, height, tile_size, geom)
        alpha = 1 - T
        rgbs.append(acc[..., :3] + T[..., None] * background)
        depths.append(torch.where(alpha > 1e-6, acc[..., 3] / alpha.clamp(min=1e-6), torch.zeros_like(alpha)))
        alphas.append(alpha)
        feats.append(acc[..., 4:] if features is not None else None)
        means2d_all.append(means2d)
        radii_all.append(radii)
    return RenderOutput(
        rgb=torch.stack(rgbs),
        depth=torch.stack(depths),
        alpha=torch.stack(alphas),
        features=torch.stack(feats) if features is not None else None,
        means2d=means2d_all,
        radii=torch.stack(radii_all),
        backend=name,
    )


def _checked_viewmats(
    means, quats, scales, opacities, colors, viewmats, Ks, width, height, features, cam2worlds
) -> Tensor:
    """The world-to-camera matrices [V, 4, 4] (inverted from cam2worlds when given those), after checking every
    input's shape and the image size; ValueError naming the first bad one."""
    if (viewmats is None) == (cam2worlds is None):
        raise ValueError("give exactly one of viewmats (world-to-camera) and cam2worlds")
    if viewmats is None:
        _check("cam2worlds", cam2worlds, (None, 4, 4))
        viewmats = torch.linalg.inv(cam2worlds)
    N = means.shape[0]
    _check("means", means, (None, 3))
    _check("quats", quats, (N, 4))
    _check("scales", scales, (N, 3))
    _check("opacities", opacities, (N,))
    _check("colors", colors, (N, 3))
    _check("viewmats", viewmats, (None, 4, 4))
    _check("Ks", Ks, (viewmats.shape[0], 3, 3))
    if features is not None:
        _check("features", features, (N, None))
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    return viewmats


def _project(name: str, ext, means, quats, scales, opacities, viewmat, K, width, height, near, eps2d):
    """One camera's screen means, conics, depths and radii from the cpp or the torch backend."""
    if name == "cpp":
        return cpp_backend.project(ext, means, quats, scales, opacities, viewmat, K, width, height, near, eps2d)
    return torch_backend.project(means, quats, scales, opacities, viewmat, K, width, height, near, eps2d)


def _composite(name: str, ext, means2d, conics, opacities, chans, z, radii, width, height, tile_size, geom: int):
    """(accumulated channels [H, W, C], transmittance [H, W]) of one camera; channels from `geom` on reach only
    themselves, not the geometry (the cpp backend detaches them itself, the torch one composites them apart)."""
    if name == "cpp":
        return cpp_backend.composite(ext, means2d, conics, opacities, chans, z, radii, width, height, tile_size, geom)
    acc, T = torch_backend.composite_tiles(
        means2d, conics, opacities, chans[:, :geom], z, radii, width, height, tile_size
    )
    if geom < chans.shape[1]:
        acc_f, _ = torch_backend.composite_tiles(
            means2d.detach(),
            conics.detach(),
            opacities.detach(),
            chans[:, geom:],
            z,
            radii,
            width,
            height,
            tile_size,
        )
        acc = torch.cat([acc, acc_f], dim=-1)
    return acc, T


def _rasterize_gsplat(
    means,
    quats,
    scales,
    opacities,
    colors,
    viewmats,
    Ks,
    width,
    height,
    features,
    background,
    near,
    eps2d,
    detach_feature_geometry,
) -> RenderOutput:
    """gsplat's CUDA rasterizer (quaternions converted to its wxyz order). Not exercised on CPU machines.

    `means2d` holds one [V,N,2] tensor (gsplat projects all cameras at once); the densification
    strategy reads its gradient per camera.
    """
    from gsplat import rasterization

    V = viewmats.shape[0]
    wxyz = quats[:, [3, 0, 1, 2]]

    def run(values, bg, m, q, s, o):
        return rasterization(
            m,
            q,
            s,
            o,
            values,
            viewmats,
            Ks,
            width,
            height,
            near_plane=near,
            eps2d=eps2d,
            render_mode="RGB+ED",
            packed=False,
            backgrounds=bg.expand(V, -1),
        )

    joint = features is not None and not detach_feature_geometry
    values = torch.cat([colors, features], dim=1) if joint else colors
    bg = torch.cat([background, background.new_zeros(values.shape[1] - 3)])
    render, alpha, meta = run(values, bg, means, wxyz, scales, opacities)
    feats = render[..., 3:-1] if joint else None
    if features is not None and not joint:
        # A second pass with detached geometry, so feature losses reach only the features.
        f_render, _, _ = run(
            features,
            features.new_zeros(features.shape[1]),
            means.detach(),
            wxyz.detach(),
            scales.detach(),
            opacities.detach(),
        )
        feats = f_render[..., :-1]
    radii = meta["radii"]
    return RenderOutput(
        rgb=render[..., :3],
        depth=render[..., -1],
        alpha=alpha[..., 0],
        features=feats,
        means2d=[meta["means2d"]],
        radii=radii.reshape(V, means.shape[0], -1).amax(-1),
        backend="gsplat",
    )


__all__ = ["BACKENDS", "RenderOutput", "rasterize", "resolve_backend"]
