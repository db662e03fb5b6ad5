"""The rasterizer backends against a naive dense reference and finite differences."""

from __future__ import annotations

import pytest
import torch

from recon.rasterize import _cpp, rasterize, torch_backend

pytestmark = pytest.mark.numerics  # outcome-sensitive: .ci/run runs these again under a second CPU variant

BACKENDS = ["torch"] + (["cpp"] if _cpp.load() is not None else [])
PARAM_NAMES = ("means", "quats", "scales", "opacities", "colors", "features")


def small_scene(n: int = 60, size: int = 24, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    dt = torch.float64
    means = (torch.rand(n, 3, generator=g, dtype=dt) - 0.5) * 0.3
    means[:, 2] += 1.0
    params = {
        "means": means,
        "quats": torch.randn(n, 4, generator=g, dtype=dt),
        "scales": torch.rand(n, 3, generator=g, dtype=dt) * 0.03 + 0.01,
        # Some near-opaque Gaussians so that pixels terminate early and alpha clamps at 0.99.
        "opacities": torch.rand(n, generator=g, dtype=dt) * 0.95 + 0.05,
        "colors": torch.rand(n, 3, generator=g, dtype=dt),
        "features": torch.randn(n, 4, generator=g, dtype=dt),
    }
    f = 1.25 * size
    cams = {
        "viewmats": torch.eye(4, dtype=dt)[None],
        "Ks": torch.tensor([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1]], dtype=dt)[None],
        "width": size,
        "height": size,
    }
    weights = [torch.randn(1, size, size, k, generator=g, dtype=dt) for k in (3, 1, 1, 4)]
    return params, cams, weights


def dense_reference(params, cams, background):
    """Every Gaussian against every pixel, depth-sorted, in float64."""
    K, V, W, H = cams["Ks"][0], cams["viewmats"][0], cams["width"], cams["height"]
    means2d, conics, z, radii = torch_backend.project(
        params["means"], params["quats"], params["scales"], params["opacities"], V, K, W, H, 0.01, 0.3
    )
    chans = torch.cat([params["colors"], z[:, None], params["features"]], 1)
    acc, T = torch_backend.composite_full(means2d, conics, params["opacities"], chans, z, radii, W, H)
    alpha = 1 - T
    return acc[..., :3] + T[..., None] * background, acc[..., 3] / alpha.clamp(min=1e-6), alpha, acc[..., 4:]


def scalar_loss(backend, params, cams, weights, background):
    out = rasterize(**params, **cams, background=background, backend=backend)
    return (
        (out.rgb * weights[0]).sum()
        + (out.depth[..., None] * weights[1]).sum()
        + (out.alpha[..., None] * weights[2]).sum()
        + (out.features * weights[3]).sum()
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_backend_matches_dense_reference(backend):
    params, cams, _ = small_scene()
    background = torch.tensor([0.2, 0.3, 0.4], dtype=torch.float64)
    out = rasterize(**params, **cams, background=background, backend=backend)
    assert out.backend == backend
    rgb, depth, alpha, feats = dense_reference(params, cams, background)
    assert alpha.max() > 0.99, "the scene should have pixels that terminate early"
    torch.testing.assert_close(out.rgb[0], rgb, atol=1e-10, rtol=0)
    torch.testing.assert_close(out.alpha[0], alpha, atol=1e-10, rtol=0)
    torch.testing.assert_close(out.features[0], feats, atol=1e-10, rtol=0)
    covered = alpha > 0.05
    torch.testing.assert_close(out.depth[0][covered], depth[covered], atol=1e-9, rtol=0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_gradients_match_finite_differences(backend):
    params, cams, weights = small_scene(n=40, size=20, seed=1)
    background = torch.tensor([0.2, 0.3, 0.4], dtype=torch.float64)
    leaves = {k: v.clone().requires_grad_() for k, v in params.items()}
    scalar_loss(backend, leaves, cams, weights, background).backward()
    g = torch.Generator().manual_seed(2)
    eps = 1e-6
    for name in PARAM_NAMES:
        grad = leaves[name].grad.reshape(-1)
        assert grad.abs().max() > 0, f"no gradient reaches {name}"
        for j in torch.randperm(grad.numel(), generator=g)[:12].tolist():
            plus = {k: v.clone() for k, v in params.items()}
            minus = {k: v.clone() for k, v in params.items()}
            plus[name].view(-1)[j] += eps
            minus[name].view(-1)[j] -= eps
            fd = (
                scalar_loss(backend, plus, cams, weights, background)
                - scalar_loss(backend, minus, cams, weights, background)
            ).item() / (2 * eps)
            assert abs(fd - grad[j].item()) <= 1e-5 * max(1.0, abs(fd)), (name, j, fd, grad[j].item())


@pytest.mark.skipif("cpp" not in BACKENDS, reason="no C++ compiler")
def test_cpp_and_torch_agree_in_float32_on_a_bigger_scene():
    g = torch.Generator().manual_seed(3)
    n, size = 3000, 64
    means = (torch.rand(n, 3, generator=g) - 0.5) * 0.4
    means[:, 2] += 1.0
    params = dict(
        means=means,
        quats=torch.randn(n, 4, generator=g),
        scales=torch.rand(n, 3, generator=g) * 0.01 + 0.003,
        opacities=torch.rand(n, generator=g),
        colors=torch.rand(n, 3, generator=g),
        features=torch.randn(n, 8, generator=g),
    )
    cams = dict(
        viewmats=torch.eye(4)[None],
        Ks=torch.tensor([[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]])[None],
        width=size,
        height=size,
    )
    a = rasterize(**params, **cams, backend="cpp")
    b = rasterize(**params, **cams, backend="torch")
    assert (a.rgb - b.rgb).abs().max() < 1e-3
    assert (a.features - b.features).abs().max() < 1e-3


def test_rasterize_rejects_bad_shapes():
    params, cams, _ = small_scene(n=5, size=8)
    with pytest.raises(ValueError, match="quats"):
        rasterize(**{**params, "quats": params["quats"][:, :3]}, **cams)
    with pytest.raises(ValueError, match="backend"):
        rasterize(**params, **cams, backend="vulkan")


@pytest.mark.parametrize("backend", BACKENDS)
def test_detached_feature_geometry_sends_feature_gradients_to_features_only(backend):
    params, cams, weights = small_scene(n=30, size=16, seed=4)
    leaves = {k: v.clone().requires_grad_() for k, v in params.items()}
    out = rasterize(**leaves, **cams, backend=backend, detach_feature_geometry=True)
    (out.features * weights[3]).sum().backward()
    assert leaves["features"].grad.abs().max() > 0
    for name in ("means", "quats", "scales", "opacities"):
        assert leaves[name].grad is None or leaves[name].grad.abs().max() == 0, name
    # Colour gradients still move the geometry.
    leaves = {k: v.clone().requires_grad_() for k, v in params.items()}
    out = rasterize(**leaves, **cams, backend=backend, detach_feature_geometry=True)
    (out.rgb * weights[0]).sum().backward()
    assert leaves["means"].grad.abs().max() > 0


def test_cam2world_input_gives_the_same_image():
    params, cams, _ = small_scene(n=20, size=12)
    a = rasterize(**params, **cams)
    c2w = torch.linalg.inv(cams["viewmats"])
    b = rasterize(**params, **{**cams, "viewmats": None}, cam2worlds=c2w)
    torch.testing.assert_close(a.rgb, b.rgb)


def test_falls_back_to_torch_with_a_warning_when_no_compiler(monkeypatch):
    from recon import rasterize as rz

    monkeypatch.setattr(rz._cpp, "load", lambda: None)
    with pytest.warns(RuntimeWarning, match="pure-PyTorch"):
        assert rz.resolve_backend("auto", torch.device("cpu")) == "torch"
    with pytest.raises(RuntimeError, match="could not be built"):
        rz.resolve_backend("cpp", torch.device("cpu"))
