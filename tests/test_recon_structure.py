"""recon structure: densification on a toy model, the prior interface, presets in the package and in a wheel."""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from recon import Guidance, NoGuidance, available_presets, load_preset
from recon.config import StrategyConfig, preset_dir
from recon.gaussians import GaussianModel
from recon.rasterize import RenderOutput
from recon.strategy import DensifyStrategy
from recon.views import Workspace

ROOT = Path(__file__).resolve().parents[1]
SOURCE_PRESETS = sorted(p.name for p in (ROOT / "recon" / "presets").glob("*.yaml"))

# -- densification ------------------------------------------------------------------------------

WORKSPACE = Workspace(np.zeros(3), np.ones(3))  # extent sqrt(3): clone below 0.0173 m, prune above 0.173 m
SIZE = (100, 80)  # W, H of the fake render: pixel gradients times (W/2, H/2) are the NDC gradients


def _toy_model() -> tuple[GaussianModel, list[float]]:
    """Eight Gaussians whose fate under the 3DGS rule is known; returns the model and each one's pixel gradient.

    0, 1: high gradient, small (clone)        2: high gradient, large (split into two)
    3: faint (prune)   4: huge (prune)   5: outside the workspace (prune)   6, 7: kept as they are
    """
    means = torch.tensor(
        [
            [0.2, 0.2, 0.2],
            [0.3, 0.3, 0.3],
            [0.5, 0.5, 0.5],
            [0.4, 0.6, 0.5],
            [0.6, 0.4, 0.5],
            [1.5, 0.5, 0.5],
            [0.7, 0.7, 0.7],
            [0.8, 0.2, 0.3],
        ]
    )
    scale = torch.tensor([0.005, 0.005, 0.05, 0.005, 0.3, 0.005, 0.005, 0.01])
    opacity = torch.tensor([0.5, 0.5, 0.5, 0.001, 0.5, 0.5, 0.5, 0.5])
    quats = torch.zeros(8, 4)
    quats[:, 3] = 1.0
    model = GaussianModel(
        means, torch.log(scale)[:, None].repeat(1, 3), quats, torch.logit(opacity), torch.zeros(8, 3), torch.randn(8, 4)
    )
    grads = [0.01, 0.02, 0.03, 0.0, 0.0, 0.0, 0.0, 1e-7]  # px; 0.01 px -> 0.5 NDC units, far above the threshold
    return model, grads


def _fake_render(grads: list[float], views: int = 2) -> RenderOutput:
    """A render whose screen-space means carry the given gradient (along x) in every view; all Gaussians visible."""
    n = len(grads)
    means2d = []
    for _ in range(views):
        m = torch.zeros(n, 2, requires_grad=True)
        m.grad = torch.tensor([[g, 0.0] for g in grads])
        means2d.append(m)
    z = torch.zeros(views, 1, 1)
    return RenderOutput(z, z, z, None, means2d, torch.ones(views, n), "fake")


def _optimizer(model: GaussianModel) -> torch.optim.Adam:
    opt = torch.optim.Adam([{"params": [p], "lr": 1e-3, "name": k} for k, p in model.params.items()])
    for p in model.params.values():  # one step so that Adam holds moments (distinct per row) to carry along
        p.grad = torch.arange(p.numel(), dtype=p.dtype).reshape(p.shape)
    opt.step()
    opt.zero_grad(set_to_none=True)
    return opt


def _strategy(**kw) -> DensifyStrategy:
    cfg = StrategyConfig(densify_start=5, densify_stop=50, densify_every=5, **kw)
    return DensifyStrategy(cfg, WORKSPACE)


def test_densify_clones_small_splits_large_and_prunes_faint_huge_and_stray_gaussians():
    torch.manual_seed(0)
    model, grads = _toy_model()
    opt = _optimizer(model)
    parents = {k: v.detach().clone() for k, v in model.params.items()}
    moments = opt.state[model.params["means"]]["exp_avg"].clone()
    strategy = _strategy()
    strategy.step_post_backward(model, opt, _fake_render(grads), 5, SIZE)

    (record,) = strategy.history
    assert record == {"step": 5, "before": 8, "cloned": 2, "split": 1, "pruned": 3, "after": 8 - 1 - 3 + 2 + 2}
    assert len(model) == 8
    means = model.means.detach()
    # Survivors first, in order, then the clones, then the split's two children.
    kept = [0, 1, 6, 7]
    torch.testing.assert_close(means[:4], parents["means"][kept])
    torch.testing.assert_close(means[4:6], parents["means"][[0, 1]])  # clones sit on their parents
    children = means[6:]
    assert (children - parents["means"][2]).abs().max() < 4 * 0.05  # sampled inside the parent
    assert not torch.equal(children[0], children[1])
    torch.testing.assert_close(model.params["log_scales"].detach()[6:], parents["log_scales"][[2, 2]] - math.log(1.6))
    # The optimizer now holds the new parameters, Adam moments following the rows (zeros for new rows).
    for group in opt.param_groups:
        assert group["params"][0] is model.params[group["name"]]
    state = opt.state[model.params["means"]]["exp_avg"]
    torch.testing.assert_close(state[:4], moments[kept])
    assert torch.count_nonzero(state[4:]) == 0
    assert strategy.grad_sum is None  # statistics restart after an edit


def test_densify_runs_only_on_its_schedule():
    model, grads = _toy_model()
    opt = _optimizer(model)
    strategy = _strategy()
    for step in (0, 3, 4, 6, 50, 55):  # before densify_start, off the period, at or after densify_stop
        strategy.step_post_backward(model, opt, _fake_render(grads), step, SIZE)
    assert strategy.history == [] and len(model) == 8
    strategy.step_post_backward(model, opt, _fake_render(grads), 10, SIZE)
    assert [r["step"] for r in strategy.history] == [10]


def test_densify_keeps_the_highest_gradients_within_the_cap():
    """With room for two new Gaussians, only the one with the highest gradient (2, large: split) is densified."""
    torch.manual_seed(0)
    model, grads = _toy_model()
    opt = _optimizer(model)
    strategy = _strategy(max_gaussians=10)
    strategy.step_post_backward(model, opt, _fake_render(grads), 5, SIZE)
    (record,) = strategy.history
    assert (record["cloned"], record["split"], record["pruned"]) == (0, 1, 3)
    assert record["after"] == len(model) == 8 - 1 - 3 + 2


def test_gradient_statistics_average_over_the_views_that_see_a_gaussian():
    """A gradient seen by one of two views counts once (the mean over the views that see it), not halved."""
    model, grads = _toy_model()
    opt = _optimizer(model)
    strategy = _strategy()
    out = _fake_render(grads)
    out.radii[1] = 0  # the second view sees none of them
    strategy.step_post_backward(model, opt, out, 1, SIZE)  # accumulate only
    avg = strategy.grad_sum / strategy.grad_count
    torch.testing.assert_close(avg, torch.tensor(grads) * SIZE[0] / 2)


# -- the prior interface ----------------------------------------------------------------------


def test_every_prior_is_a_guidance_and_a_guidance_must_say_its_loss():
    from recon.priors.shelf import ShelfPrior
    from recon.priors.text import TextGuidance
    from recon.priors.zero123 import Zero123Guidance

    for cls in (NoGuidance, ShelfPrior, TextGuidance, Zero123Guidance):
        assert issubclass(cls, Guidance), cls

    class Silent(Guidance):
        pass

    with pytest.raises(TypeError):
        Silent()

    class Minimal(Guidance):
        def loss(self, model, render, step):
            return model.means.sum() * 0.0

    g = Minimal()
    model, _ = _toy_model()
    assert g.instance_loss(None, model.means, 1, "can", 0) is None
    assert g.summary() is None and g.fallback_mesh(1, model, 0) is None
    g.prepare(model, 0)


# -- presets inside the package ---------------------------------------------------------------


def test_every_packaged_preset_loads_by_name():
    names = available_presets()
    assert [f"{n}.yaml" for n in names] == SOURCE_PRESETS and "cgc_fast" in names
    assert {p.name for p in preset_dir().iterdir() if p.name.endswith(".yaml")} == set(SOURCE_PRESETS)
    for name in names:
        config = load_preset(name)
        assert config.name == name
        assert config.strategy.densify_start < config.strategy.densify_stop
    # base: inheritance among packaged presets (dreamgrasp_builtin_300 -> dreamgrasp_fast -> ... -> cgc_fast)
    builtin = load_preset("dreamgrasp_builtin_300")
    assert (builtin.guidance, builtin.instance_guidance, builtin.prior.start) == ("builtin", "builtin", 30)
    assert builtin.refine.iterations == 300 and builtin.strategy.densify_every == 50
    fast = load_preset("dreamgrasp_builtin_fast")  # recon-bench's: the same chain, a short schedule from the beliefs
    assert (fast.guidance, fast.instance_guidance, fast.model.init) == ("builtin", "builtin", "belief")
    assert (fast.coarse.iterations, fast.refine.iterations) == (80, 45)
    assert fast.coarse.sifr_weight == builtin.coarse.sifr_weight
    from agents.registry import preset_of

    agent = load_preset(preset_of("dreamgrasp"))  # the agent's: that schedule, solids of revolution, plain region
    assert agent.name == "dreamgrasp_agent_fast" and (agent.coarse.iterations, agent.refine.iterations) == (80, 45)
    assert (agent.prior.symmetry, agent.prior.occlusion_aware, fast.prior.symmetry) == ("rotational", False, "auto")


def test_a_yaml_path_inherits_a_packaged_preset_and_a_relative_file(tmp_path):
    (tmp_path / "mine.yaml").write_text("base: cgc_fast\nseed: 7\ncoarse:\n  iterations: 12\n")
    (tmp_path / "child.yaml").write_text("base: mine.yaml\nstrategy:\n  densify_every: 3\n")
    config = load_preset(tmp_path / "child.yaml")
    assert (config.name, config.seed, config.coarse.iterations) == ("child", 7, 12)
    assert config.strategy.densify_every == 3 and config.strategy.densify_start == 50  # the rest from cgc_fast
    with pytest.raises(FileNotFoundError, match="cgc_fast"):  # the message lists what there is
        load_preset("no_such_preset")
    with pytest.raises(KeyError, match="densify_start"):  # the old densification names are refused, with a hint
        load_preset("cgc_fast", {"strategy": {"refine_start": 10}})


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """A wheel built from a copy of the project (no build isolation: nothing is downloaded)."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "*.so", "build")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    for package in ("recon", "agents", "dreamgrasp_env"):
        shutil.copytree(ROOT / package, src / package, ignore=ignore)
    out = tmp / "dist"
    cmd = [sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "--no-build-isolation", "-q", "-w", str(out)]
    subprocess.run(cmd, check=True, capture_output=True, timeout=300)
    (path,) = out.glob("dreamgrasp-*.whl")
    return path


def test_the_wheel_carries_every_preset(wheel):
    assert {"cgc_fast.yaml", "dreamgrasp_builtin_fast.yaml"} <= set(SOURCE_PRESETS)
    with zipfile.ZipFile(wheel) as z:
        packaged = sorted(Path(n).name for n in z.namelist() if n.startswith("recon/presets/") and n.endswith(".yaml"))
        assert packaged == SOURCE_PRESETS
        for name in SOURCE_PRESETS:
            assert z.read(f"recon/presets/{name}") == (ROOT / "recon" / "presets" / name).read_bytes()


def test_every_preset_loads_from_the_installed_wheel(wheel, tmp_path):
    """Installed from the wheel (not editable, away from the source tree), load_preset finds every preset."""
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(target), str(wheel)],
        check=True,
        capture_output=True,
        timeout=300,
    )
    script = (
        "import recon\n"
        "from recon import available_presets, load_preset\n"
        "print(recon.__file__)\n"
        "for name in available_presets():\n"
        "    assert load_preset(name).name == name\n"
        "    print(name)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    run = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr
    first, *names = run.stdout.split()
    assert Path(first).resolve().is_relative_to(target.resolve())  # the installed copy, not the source tree
    assert [f"{n}.yaml" for n in names] == SOURCE_PRESETS
