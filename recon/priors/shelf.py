"""The built-in shelf prior: a belief about each object's unseen back, with no weights and little compute.

What the diffusion prior supplies in the paper (what the back of an object looks like) is supplied
here by facts that hold on a shelf:
- rays through background pixels reach the shelf surface unobstructed: that space is free;
- objects rest on the board and stay inside the walls (the workspace box);
- upright household objects are mostly rotationally symmetric about a vertical axis, or
  mirror-symmetric, so the seen front predicts the back.

A symmetric solid is fitted to each instance's silhouettes once (`silhouette_beliefs`: the masks are
exact, and on uniformly coloured objects silhouettes are the only reliable depth cue), and its
surface is sampled as small opaque Gaussians. The loss
renders the model and the belief from novel cameras around each instance (most of them behind or
beside it) and matches alpha and depth: the model is carved where the belief is empty and pulled
to the believed back surface where it is not.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
import trimesh
from scipy import ndimage
from torch import Tensor

from recon.cameras import NovelCameras, hemisphere_cameras
from recon.config import PriorConfig
from recon.gaussians import GaussianModel, project_points
from recon.priors.base import Guidance
from recon.rasterize import RenderOutput, rasterize
from recon.views import Views, Workspace

SYMMETRIES = ("rotational", "mirror")
FRAMED_KEEP = 0.7  # median ratio of the in-frame to the frame-tolerant largest circle for the in-frame region


@dataclass
class Belief:
    """The believed solid of one instance: surface samples, how they were made, and the solid's box."""

    instance_id: int
    points: np.ndarray  # [P, 3] surface samples (world)
    spacing: float  # sample spacing (metres): the belief Gaussians' size
    kind: str  # "rotational" or "mirror"
    axis_xy: np.ndarray  # [2] the vertical symmetry axis
    lower: np.ndarray  # [3]
    upper: np.ndarray  # [3]
    slices: int  # height slices whose cross-section held a circle of min_radius
    radii: np.ndarray | None = None  # [Z] rotational: radius per slice from the board up (0 above the top)
    z0: float = 0.0  # the board
    slice_height: float = 0.01

    @functools.cached_property
    def _tree(self):
        from scipy.spatial import cKDTree

        return cKDTree(self.points)

    def distance_outside(self, points: np.ndarray) -> np.ndarray:
        """[N] metres from each point to the believed solid (0 inside)."""
        if self.radii is None:  # mirror sections: the distance to the nearest surface sample, less a sample spacing
            d, _ = self._tree.query(points)
            inside = np.all((points >= self.lower) & (points <= self.upper), axis=1)
            return np.where(inside, 0.0, np.maximum(d - self.spacing, 0.0))
        # Heights at or above the top slice (the cap lies exactly on its upper face) take the top slice's radius:
        # the slice above has radius 0, which put the cap's own samples up to a radius outside the solid.
        top = int(np.flatnonzero(self.radii > 0).max()) if (self.radii > 0).any() else len(self.radii) - 1
        k = np.clip(((points[:, 2] - self.z0) / self.slice_height).astype(int), 0, top)
        radial = np.hypot(points[:, 0] - self.axis_xy[0], points[:, 1] - self.axis_xy[1]) - self.radii[k]
        vertical = np.maximum(points[:, 2] - self.upper[2], 0.0) + np.maximum(self.z0 - points[:, 2], 0.0)
        return np.hypot(np.maximum(radial, 0.0), vertical)

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    @property
    def radius(self) -> float:
        return float(0.5 * np.linalg.norm(self.upper - self.lower))

    def mesh(self) -> trimesh.Trimesh:
        """The believed solid as a closed mesh (convex hull of its surface samples)."""
        return trimesh.convex.convex_hull(self.points)

    def as_dict(self) -> dict:
        return {
            "id": self.instance_id, "kind": self.kind, "axis_xy": self.axis_xy.tolist(),
            "lower": self.lower.tolist(), "upper": self.upper.tolist(), "slices": self.slices,
            "samples": len(self.points),
        }  # fmt: skip


def _boundary_points(region: np.ndarray, xs: np.ndarray, ys: np.ndarray, stride: int) -> np.ndarray:
    """Centres of a 2D region's boundary cells (every `stride`-th along each axis), as [P, 2] xy."""
    inner = ndimage.binary_erosion(region)
    edge = region & ~inner
    ii, jj = np.nonzero(edge)
    pts = np.stack([xs[ii], ys[jj]], -1)
    if stride > 1 and len(pts) > 8:
        key = (ii // stride) * 100003 + jj // stride  # one point per stride x stride block
        _, first = np.unique(key, return_index=True)
        pts = pts[first]
    return pts


def _fill_points(region: np.ndarray, xs: np.ndarray, ys: np.ndarray, stride: int) -> np.ndarray:
    ii, jj = np.nonzero(region[::stride, ::stride])
    return np.stack([xs[::stride][ii], ys[::stride][jj]], -1)


def edge_distance(region: np.ndarray) -> np.ndarray:
    """Per cell of a 2D bool region, the Euclidean distance (in cells) to the nearest cell outside it, the
    plane's border counting as outside: `ndimage.distance_transform_edt(np.pad(region, 1))[1:-1, 1:-1]`.

    Computed on the region's box plus a one-cell ring (all outside): the nearest outside cell of any cell
    in the box is never beyond that ring, so this is the whole-plane transform at a fraction of its cost.
    """
    out = np.zeros(region.shape)
    rows, cols = np.flatnonzero(region.any(1)), np.flatnonzero(region.any(0))
    if len(rows) == 0:
        return out
    padded = np.pad(region, 1)  # padded index = index + 1
    r0, r1, c0, c1 = rows[0], rows[-1] + 3, cols[0], cols[-1] + 3
    out[r0 : r1 - 2, c0 : c1 - 2] = ndimage.distance_transform_edt(padded[r0:r1, c0:c1])[1:-1, 1:-1]
    return out


def plane_labels(views: Views, xs: np.ndarray, ys: np.ndarray, z: float) -> np.ndarray:
    """[V, nx, ny] mask id seen at each cell of the plane at height z (-1 where outside a view's frame)."""
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = torch.tensor(np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], -1), dtype=torch.float32)
    pix, _, inside = project_points(pts, views.to("cpu"))
    W, H = views.size
    col, row = pix[..., 0].long().clamp(0, W - 1), pix[..., 1].long().clamp(0, H - 1)
    masks = views.masks.cpu()
    lab = torch.stack([masks[v, row[v], col[v]] for v in range(views.count)])
    lab = torch.where(inside, lab, torch.full_like(lab, -1))
    return lab.reshape(views.count, len(xs), len(ys)).numpy()


def silhouette_beliefs(views: Views, workspace: Workspace, floor_z: float, cfg: PriorConfig) -> dict[int, Belief]:
    """Believed solids of every instance from the input silhouettes, the board and vertical-axis symmetry.

    For each height slice, the region where every view sees instance k is the visual hull's
    cross-section for k. A body of revolution is tangent to the silhouette rays of every view, so its
    cross-section is the largest circle inside that region: the vertical axis is the median centre
    of those circles over the slices, the radius at each height the distance from the axis to the
    region's edge. Where k is hidden behind another object in some view, the generous region (every
    view sees some object, one sees k) stands in, its radius capped at the largest unoccluded one;
    the generous region alone would put objects into the hull's ghosts (where one view sees k and
    the other another object). "mirror" keeps, instead of the disc, the region intersected with its
    reflection through the plane through the axis that faces the cameras. The solid reaches down
    to the board (objects rest on it; their feet are often hidden).
    """
    if cfg.symmetry not in SYMMETRIES:
        raise KeyError(f"unknown prior.symmetry {cfg.symmetry!r}; choose one of {SYMMETRIES}")
    cell = cfg.grid_cell
    xs = np.arange(workspace.lower[0] + cell / 2, workspace.upper[0], cell)
    ys = np.arange(workspace.lower[1] + cell / 2, workspace.upper[1], cell)
    zs = np.arange(floor_z + cfg.slice_height / 2, workspace.upper[2], cfg.slice_height)
    ids = sorted(int(i) for i in torch.unique(views.masks).tolist() if i > 0)
    strict_d: dict[int, list[np.ndarray]] = {i: [] for i in ids}
    framed_d: dict[int, list[np.ndarray]] = {i: [] for i in ids}
    loose_d: dict[int, list[np.ndarray]] = {i: [] for i in ids}
    regions: dict[int, list[np.ndarray]] = {i: [] for i in ids}
    framed_regions: dict[int, list[np.ndarray]] = {i: [] for i in ids}

    def edt(region: np.ndarray) -> np.ndarray:  # distance to the region's edge (the workspace's edge counts)
        return edge_distance(region) * cell

    for z in zs:
        lab = plane_labels(views, xs, ys, float(z))
        objects = (lab != 0).all(0)
        for i in ids:
            framed = (lab == i).all(0)  # every view sees i (inside every frame)
            strict = ((lab == i) | (lab < 0)).all(0) & (lab == i).any(0)  # outside a view's frame counts as i
            loose = objects & (lab == i).any(0)
            regions[i].append(strict if strict.any() else loose)
            framed_regions[i].append(framed if framed.any() else loose)
            strict_d[i].append(edt(strict))
            framed_d[i].append(edt(framed))
            loose_d[i].append(edt(loose))
    eyes = views.cam2world[:, :3, 3].detach().cpu().numpy()
    camera_xy = eyes[:, :2].mean(0)
    stride = max(1, round(cfg.sample_spacing / cell))
    beliefs: dict[int, Belief] = {}
    for i in ids:
        sd, ld = strict_d[i], loose_d[i]  # per slice [nx, ny] (kept as lists: stacking them cost more than the rest)
        # The region inside every frame alone, unless a frame cuts the object's cross-sections (their largest
        # circles shrink there). Past a view's frame edge the strict region runs on along the other view's rays,
        # and its largest circle can sit out there (4 objects seed 5: a wine glass inside both frames got its
        # axis 12 cm off, beyond view 1's edge).
        framed_best = np.array([x.max() for x in framed_d[i]])
        strict_best = np.array([x.max() for x in sd])
        ok = strict_best >= cfg.min_radius
        kept = float(np.quantile(framed_best[ok] / strict_best[ok], 0.75)) if ok.any() else 0.0
        if kept >= FRAMED_KEEP and (framed_best >= cfg.min_radius).sum() >= cfg.min_unoccluded_slices:
            sd, regions[i] = framed_d[i], framed_regions[i]
        sd_best = np.array([x.max() for x in sd])
        strict_ok = sd_best >= cfg.min_radius
        use_strict = strict_ok.sum() >= cfg.min_unoccluded_slices
        d = sd if use_strict else ld
        best = sd_best if use_strict else np.array([x.max() for x in ld])
        usable = best >= cfg.min_radius
        if not usable.any():
            continue
        flat = np.array([x.argmax() for x in d])
        cx, cy = xs[flat // len(ys)], ys[flat % len(ys)]
        w = best * usable
        axis = np.array([_weighted_median(cx, w), _weighted_median(cy, w)])
        ai = int(np.clip(np.round((axis[0] - xs[0]) / cell), 0, len(xs) - 1))
        aj = int(np.clip(np.round((axis[1] - ys[0]) / cell), 0, len(ys) - 1))
        radius = np.array([x[ai, aj] for x in sd])
        loose_radius = np.array([x[ai, aj] for x in ld])
        if strict_ok.any():  # occluded slices: the generous region, no wider than the object is elsewhere
            cap = radius.max()
            radius = np.where(radius >= cfg.min_radius, radius, np.minimum(loose_radius, cap))
        else:
            radius = loose_radius
        solid = np.flatnonzero(radius >= cfg.min_radius)
        if len(solid) == 0:
            continue
        top = solid.max()
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        towards = axis - camera_xy
        towards /= max(np.linalg.norm(towards), 1e-9)
        rows_per_slice = max(1, math.ceil(cfg.slice_height / cfg.sample_spacing))
        samples, sections = [], []
        for b in range(top + 1):  # slices below the lowest solid one take its radius: resting on the board
            r = radius[b] if radius[b] >= cfg.min_radius else radius[solid.min()] if b < solid.min() else 0.0
            if r <= 0:
                continue
            disc = (gx - axis[0]) ** 2 + (gy - axis[1]) ** 2 <= r * r
            if cfg.symmetry == "mirror":
                region = regions[i][b]
                depth = (gx - axis[0]) * towards[0] + (gy - axis[1]) * towards[1]
                mx, my = gx - 2 * depth * towards[0], gy - 2 * depth * towards[1]
                mi = np.clip(np.round((mx - xs[0]) / cell).astype(int), 0, len(xs) - 1)
                mj = np.clip(np.round((my - ys[0]) / cell).astype(int), 0, len(ys) - 1)
                section = region & region[mi, mj]
                section = section if section.any() else disc
            else:
                section = disc
            sections.append((b, section))
            ring = _boundary_points(section, xs, ys, stride)
            for k in range(rows_per_slice):
                zr = zs[b] - cfg.slice_height / 2 + (k + 0.5) * cfg.slice_height / rows_per_slice
                samples.append(np.concatenate([ring, np.full((len(ring), 1), zr)], -1))
        b_top, top_section = sections[-1]
        cap = _fill_points(top_section, xs, ys, stride)
        samples.append(np.concatenate([cap, np.full((len(cap), 1), zs[b_top] + cfg.slice_height / 2)], -1))
        pts = np.concatenate(samples)
        spacing = max(cfg.sample_spacing, cell)
        radii = None
        if cfg.symmetry == "rotational":
            radii = np.zeros(len(zs))
            for b in range(top + 1):
                radii[b] = radius[b] if radius[b] >= cfg.min_radius else radius[solid.min()] if b < solid.min() else 0
        beliefs[i] = Belief(i, pts, spacing, cfg.symmetry, axis, pts.min(0), pts.max(0), int(usable.sum()), radii,
                            float(floor_z), cfg.slice_height)  # fmt: skip
    return beliefs


def _weighted_median(values: np.ndarray, weights: np.ndarray) -> float:
    order = np.argsort(values)
    c = np.cumsum(weights[order])
    return float(values[order][np.searchsorted(c, 0.5 * c[-1])])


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
        return rasterize(pts, quats, scale, opacity, color, cams.viewmats.to(device), cams.Ks.to(device), cams.width,
                         cams.height, backend=self.backend)  # fmt: skip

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
            self._bank[key] = (torch.zeros(bank, H, W, device=device), torch.zeros(bank, H, W, device=device),
                               torch.zeros(bank, dtype=torch.bool))  # fmt: skip
        all_cams: NovelCameras = self._bank[(around.instance_id, "cams")]
        alpha, depth, done = self._bank[key]
        idx = torch.as_tensor(self.rng.choice(bank, size=min(count, bank), replace=False))
        cams = NovelCameras(all_cams.viewmats[idx], all_cams.Ks[idx], all_cams.width, all_cams.height,
                            all_cams.elevations[idx], all_cams.azimuths[idx])  # fmt: skip
        todo = idx[~done[idx]]
        if len(todo):
            sub = NovelCameras(all_cams.viewmats[todo], all_cams.Ks[todo], all_cams.width, all_cams.height,
                               all_cams.elevations[todo], all_cams.azimuths[todo])  # fmt: skip
            out = self._belief_render(beliefs, sub, device)
            alpha[todo.to(alpha.device)], depth[todo.to(depth.device)] = out.alpha, out.depth
            done[todo] = True
        dev_idx = idx.to(alpha.device)
        return cams, _Target(alpha[dev_idx], depth[dev_idx])

    def cameras_around(self, belief: Belief, count: int) -> NovelCameras:
        """Cameras on a hemisphere around the believed solid, at a distance that fits it in view."""
        fov = self.cfg.fov_deg
        distance = self.cfg.camera_margin * belief.radius / math.sin(math.radians(fov) / 2)
        return hemisphere_cameras(belief.centre, distance, count, self.cfg.resolution, fov, self.rng,
                                  tuple(self.cfg.elevation_range_deg))  # fmt: skip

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
        background = torch.stack([(self.views.masks[v, row[v], col[v]] == 0) & inside[v]
                                  for v in range(self.views.count)]).any(0)  # fmt: skip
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
            out = render(model, cams.viewmats.to(dev), cams.Ks.to(dev), cams.width, cams.height, self.backend,
                         features=False)  # fmt: skip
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
        excess = torch.as_tensor(np.maximum(dist - self.cfg.outside_margin, 0.0) / self.cfg.length_unit,
                                 dtype=model.means.dtype, device=model.means.device)  # fmt: skip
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
        """The believed solid of an instance the Gaussians lost (a mostly hidden object), fitted if no step did."""
        self.prepare(model, step)
        belief = self.beliefs.get(instance_id)
        return None if belief is None else belief.mesh()
