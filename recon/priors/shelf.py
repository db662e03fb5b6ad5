"""The built-in shelf prior: a belief about each object's unseen back, with no weights and little compute.

What the diffusion prior supplies in the paper (what the back of an object looks like) is supplied
here by facts that hold on a shelf:
- rays through background pixels reach the shelf surface unobstructed: that space is free;
- objects rest on the board and stay inside the walls (the workspace box);
- upright household objects are mostly rotationally symmetric about a vertical axis, or
  mirror-symmetric, so the seen front predicts the back.

A symmetric solid is fitted to each instance's silhouettes once (`recon.priors.beliefs.silhouette_beliefs`:
the numpy geometry), and its surface is sampled as small opaque Gaussians. The loss here
renders the model and the belief from novel cameras around each instance (most of them behind or
beside it) and matches alpha and depth: the model is carved where the belief is empty and pulled
to the believed back surface where it is not.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from torch import Tensor

from recon.cameras import NovelCameras, hemisphere_cameras
from recon.config import PriorConfig
from recon.gaussians import GaussianModel, project_points
from recon.priors.base import Guidance
from recon.priors.beliefs import SYMMETRIES, Belief, silhouette_beliefs
from recon.rasterize import RenderOutput, rasterize
from recon.views import Views, Workspace


@dataclass
class _Target:
    """What the losses read of a belief render: alpha and depth [V, H, W]."""

    alpha: Tensor
    depth: Tensor


class ShelfPrior(Guidance):
    """The built-in prior (see the module docstring); `loss` for the scene, `instance_loss` per instance.

    Beliefs are keyed by mask id, taken to name the same object in every view (as the env's ids do).
    """

    name = "builtin"

    def __init__(
        self, cfg: PriorConfig, views: Views, workspace: Workspace, backend: str, generator: torch.Generator
    ) -> None:
        if cfg.symmetry not in SYMMETRIES:
            raise KeyError(f"unknown prior.symmetry {cfg.symmetry!r}; choose one of {SYMMETRIES}")
        self.cfg, self.views, self.workspace, self.backend = cfg, views, workspace, backend
        self.rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
        self.beliefs: dict[int, Belief] = {}
        self._belief_gaussians: dict = {}
        self._bank: dict = {}  # camera_bank: cameras per solid and the belief renders made from them
        self.updated_at = -1
        self._hulls: dict[int, Belief] | None = None  # the carved hulls, for lost instances
        self.floor_z = float(workspace.lower[2]) if cfg.floor_z is None else float(cfg.floor_z)

    # -- belief -------------------------------------------------------------------------------
    def update(self, model: GaussianModel | None = None, step: int = 0) -> None:
        """Fit the beliefs (from the silhouettes: they do not depend on the model, so once)."""
        self.beliefs = silhouette_beliefs(self.views, self.workspace, self.floor_z, self.cfg)
        self._belief_gaussians: dict = {}
        self._bank: dict = {}
        self.updated_at = step

    def summary(self) -> dict:
        beliefs = [b.as_dict() for b in self.beliefs.values()]
        return {"name": self.name, "symmetry": self.cfg.symmetry, "beliefs": beliefs}

    def _belief_render(self, beliefs: list[Belief], cams: NovelCameras, device) -> RenderOutput:
        """Render beliefs as small opaque Gaussians (their tensors built once per belief set and device)."""
        key = (tuple(b.instance_id for b in beliefs), str(device))
        if key not in self._belief_gaussians:
            pts = torch.tensor(np.concatenate([b.points for b in beliefs]), dtype=torch.float32, device=device)
            quats = torch.zeros(len(pts), 4, device=device)
            quats[:, 3] = 1
            scale = torch.full((len(pts), 3), 0.6 * beliefs[0].spacing, device=device)
            opacity = torch.full((len(pts),), 0.98, device=device)
            self._belief_gaussians[key] = (pts, quats, scale, opacity, torch.zeros_like(pts))
        pts, quats, scale, opacity, color = self._belief_gaussians[key]
        return rasterize(
            pts,
            quats,
            scale,
            opacity,
            color,
            cams.viewmats.to(device),
            cams.Ks.to(device),
            cams.width,
            cams.height,
            backend=self.backend,
        )

    def _targets(self, beliefs: list[Belief], around: Belief, count: int, device) -> tuple[NovelCameras, _Target]:
        """`count` cameras around `around` and the render of `beliefs` from them (the loss's target).

        prior.camera_bank 0: fresh random cameras, the beliefs rendered each call. N > 0: the cameras are
        drawn from N fixed random ones per solid, and each bank camera's belief render is made once and
        kept (the beliefs never change), so a long stage renders each belief view once instead of per call.
        """
        bank = self.cfg.camera_bank
        if bank <= 0:
            cams = self.cameras_around(around, count)
            out = self._belief_render(beliefs, cams, device)
            return cams, _Target(out.alpha, out.depth)
        key = (tuple(b.instance_id for b in beliefs), around.instance_id, str(device))
        if key not in self._bank:
            if (around.instance_id, "cams") not in self._bank:
                self._bank[(around.instance_id, "cams")] = self.cameras_around(around, bank)
            H, W = self.cfg.resolution, self.cfg.resolution
            self._bank[key] = (
                torch.zeros(bank, H, W, device=device),
                torch.zeros(bank, H, W, device=device),
                torch.zeros(bank, dtype=torch.bool),
            )
        all_cams: NovelCameras = self._bank[(around.instance_id, "cams")]
        alpha, depth, done = self._bank[key]
        idx = torch.as_tensor(self.rng.choice(bank, size=min(count, bank), replace=False))
        cams = NovelCameras(
            all_cams.viewmats[idx],
            all_cams.Ks[idx],
            all_cams.width,
            all_cams.height,
            all_cams.elevations[idx],
            all_cams.azimuths[idx],
        )
        todo = idx[~done[idx]]
        if len(todo):
            sub = NovelCameras(
                all_cams.viewmats[todo],
                all_cams.Ks[todo],
                all_cams.width,
                all_cams.height,
                all_cams.elevations[todo],
                all_cams.azimuths[todo],
            )
            out = self._belief_render(beliefs, sub, device)
            alpha[todo.to(alpha.device)], depth[todo.to(depth.device)] = out.alpha, out.depth
            done[todo] = True
        dev_idx = idx.to(alpha.device)
        return cams, _Target(alpha[dev_idx], depth[dev_idx])

    def cameras_around(self, belief: Belief, count: int) -> NovelCameras:
        """Cameras on a hemisphere around the believed solid, at a distance that fits it in view."""
        fov = self.cfg.fov_deg
        distance = self.cfg.camera_margin * belief.radius / math.sin(math.radians(fov) / 2)
        return hemisphere_cameras(
            belief.centre, distance, count, self.cfg.resolution, fov, self.rng, tuple(self.cfg.elevation_range_deg)
        )

    def match_terms(self, render: RenderOutput, target: RenderOutput | _Target) -> Tensor:
        """Alpha MSE everywhere plus relative depth L1 where both are opaque."""
        alpha_t = target.alpha.detach()
        term = self.cfg.alpha_weight * torch.mean((render.alpha - alpha_t) ** 2)
        both = (alpha_t > 0.5) & (render.alpha.detach() > 0.5)
        if both.any():
            rel = (render.depth[both] - target.depth.detach()[both]).abs() / target.depth.detach()[both]
            term = term + self.cfg.depth_weight * rel.mean()
        return term

    # -- losses -------------------------------------------------------------------------------
    def free_space_and_support(self, model: GaussianModel) -> Tensor:
        """Opacity of Gaussians whose centre an input view sees as background, below the board or outside the walls."""
        means, opac = model.means, model.opacities
        pix, _, inside = project_points(means.detach(), self.views)
        W, H = self.views.size
        col, row = pix[..., 0].long().clamp(0, W - 1), pix[..., 1].long().clamp(0, H - 1)
        background = torch.stack(
            [(self.views.masks[v, row[v], col[v]] == 0) & inside[v] for v in range(self.views.count)]
        ).any(0)
        lower = torch.tensor(self.workspace.lower, dtype=means.dtype, device=means.device)
        upper = torch.tensor(self.workspace.upper, dtype=means.dtype, device=means.device)
        lower = torch.cat([lower[:2], lower.new_tensor([self.floor_z])])
        outside = (torch.relu(lower - means) + torch.relu(means - upper)).sum(-1) / self.cfg.length_unit
        free = (opac * background.float()).mean()
        support = (opac.detach() * outside).mean()
        return self.cfg.free_space_weight * free + self.cfg.support_weight * support

    def prepare(self, model: GaussianModel, step: int) -> None:
        """Fit the beliefs on first use."""
        if self.updated_at < 0:
            self.update(model, step)

    def loss(self, model: GaussianModel, render, step: int) -> Tensor:
        """Scene level (coarse and refinement stages): belief views of random instances + free space."""
        zero = model.means.sum() * 0.0
        if step < self.cfg.start:
            return zero
        self.prepare(model, step)
        total = zero + self.free_space_and_support(model)
        if not self.beliefs:
            return total
        ids = list(self.beliefs)
        all_beliefs = list(self.beliefs.values())
        total = total + self.outside_beliefs(model)
        targets = [self.beliefs[ids[self.rng.integers(len(ids))]] for _ in range(self.cfg.views)]
        if self.cfg.scene_view:
            targets.append(self.union)
        for belief in targets:
            dev = model.means.device
            cams, target = self._targets(all_beliefs, belief, 1, dev)
            out = render(
                model, cams.viewmats.to(dev), cams.Ks.to(dev), cams.width, cams.height, self.backend, features=False
            )
            total = total + self.match_terms(out, target) / len(targets)
        return total

    @property
    def union(self) -> Belief:
        """A stand-in belief whose box holds every belief: cameras around it see the whole scene."""
        lower = np.min([b.lower for b in self.beliefs.values()], axis=0)
        upper = np.max([b.upper for b in self.beliefs.values()], axis=0)
        first = next(iter(self.beliefs.values()))
        return Belief(-1, first.points, first.spacing, "union", 0.5 * (lower + upper)[:2], lower, upper, 0)

    def outside_beliefs(self, model: GaussianModel) -> Tensor:
        """Opacity of Gaussians farther than outside_margin from every believed solid (ghosts, floaters)."""
        pts = model.means.detach().cpu().numpy()
        dist = np.min([b.distance_outside(pts) for b in self.beliefs.values()], axis=0)
        excess = torch.as_tensor(
            np.maximum(dist - self.cfg.outside_margin, 0.0) / self.cfg.length_unit,
            dtype=model.means.dtype,
            device=model.means.device,
        )
        return self.cfg.outside_weight * (model.opacities * excess).mean()

    def instance_loss(self, render_instance, means: Tensor, instance_id: int, label: str, step: int) -> Tensor | None:
        """Instance level (refinement): the instance alone against its own belief from cameras around it.

        render_instance(viewmats, Ks, width, height, background=None) renders that instance's Gaussians only.
        """
        belief = self.beliefs.get(instance_id)
        if belief is None:
            return None
        cams, target = self._targets([belief], belief, self.cfg.views, means.device)
        out = render_instance(cams.viewmats.to(means.device), cams.Ks.to(means.device), cams.width, cams.height)
        return self.match_terms(out, target)

    def fallback_mesh(self, instance_id: int, model: GaussianModel, step: int) -> trimesh.Trimesh | None:
        """For an instance the Gaussians lost (a mostly hidden object): the carved two-view hull's solid (the convex
        hull of its cross-sections), not a made-up symmetric solid; the pipeline flags it (`from_prior`)."""
        if self._hulls is None:
            cfg = dataclasses.replace(self.cfg, symmetry="hull")
            self._hulls = silhouette_beliefs(self.views, self.workspace, self.floor_z, cfg)
        belief = self._hulls.get(instance_id)
        return None if belief is None else belief.mesh()
