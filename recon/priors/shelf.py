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

import dataclasses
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

SYMMETRIES = ("rotational", "mirror", "central", "box", "prism", "hull", "auto")
AUTO_ORDER = ("rotational", "box")  # "auto" keeps the solid of revolution while its silhouettes cover ...
AUTO_KEEP = 0.9  # ... this share of the object's mask pixels in every view, else the hypothesis that covers most
AUTO_PLAUSIBLE = 0.2  # a hypothesis not kept but covering within this of the kept one stays an alternative
BOX_ANGLES_DEG = tuple(range(0, 90, 5))  # the box hypothesis's yaw candidates (a rectangle repeats every 90)
FRAMED_KEEP = 0.7  # median ratio of the in-frame to the frame-tolerant largest circle for the in-frame region


@dataclass
class Belief:
    """The believed solid of one instance: surface samples, how they were made, and the solid's box."""

    instance_id: int
    points: np.ndarray  # [P, 3] surface samples (world)
    spacing: float  # sample spacing (metres): the belief Gaussians' size
    kind: str  # a SYMMETRIES kind other than "auto" (what auto chose)
    axis_xy: np.ndarray  # [2] the vertical symmetry axis
    lower: np.ndarray  # [3]
    upper: np.ndarray  # [3]
    slices: int  # height slices whose cross-section held a circle of min_radius
    radii: np.ndarray | None = None  # [Z] rotational: radius per slice from the board up (0 above the top)
    z0: float = 0.0  # the board
    slice_height: float = 0.01
    coverage: dict[str, float] | None = None  # symmetry "auto": each hypothesis's silhouette coverage
    alternatives: dict[str, np.ndarray] | None = None  # auto: surface samples [Q, 3] of the plausible others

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
            "id": self.instance_id,
            "kind": self.kind,
            "axis_xy": self.axis_xy.tolist(),
            "lower": self.lower.tolist(),
            "upper": self.upper.tolist(),
            "slices": self.slices,
            "samples": len(self.points),
            "coverage": self.coverage,
            "alternatives": sorted(self.alternatives or ()),
        }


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

    neighbours = _touching(views, ids) if cfg.occlusion_aware else None
    for z in zs:
        lab = plane_labels(views, xs, ys, float(z))
        objects = (lab != 0).all(0)
        for i in ids:
            framed = (lab == i).all(0)  # every view sees i (inside every frame)
            strict = (lab == i) | (lab < 0)  # outside a view's frame counts as i
            if neighbours is not None:  # and so does a neighbour that may hide it
                strict = strict | np.stack([np.isin(lab[v], neighbours[i][v]) for v in range(len(lab))])
            strict = strict.all(0) & (lab == i).any(0)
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
        grid = (gx, gy, xs, ys)

        shape = (regions[i], radius, solid, top, axis, towards, grid, cfg.min_radius, eyes[:, :2])

        def sections_of(kind: str, shape=shape) -> list[tuple[int, np.ndarray]]:
            return _sections(kind, *shape)

        kind, coverage = cfg.symmetry, None
        if kind == "auto":  # the simplest hypothesis whose silhouettes cover what the views show of the object
            candidates, coverage = {}, {}
            for k in AUTO_ORDER:  # the others only when the solid of revolution leaves the masks uncovered
                candidates[k] = sections_of(k)
                coverage[k] = _coverage(candidates[k], zs, cfg.slice_height, xs, ys, views, i)
                if coverage[AUTO_ORDER[0]] >= AUTO_KEEP:
                    break
            kind = max(coverage, key=lambda k: (coverage[k], -AUTO_ORDER.index(k)))
            kind = AUTO_ORDER[0] if coverage[AUTO_ORDER[0]] >= AUTO_KEEP else kind
            sections = candidates[kind]
        else:
            sections = sections_of(kind)
        pts = _surface_samples(sections, xs, ys, zs, stride, cfg)
        alternatives = None
        if coverage is not None and len(coverage) > 1:  # what the two views could not rule out, for the planners
            alternatives = {
                k: _surface_samples(candidates[k], xs, ys, zs, stride, cfg)
                for k in candidates
                if k != kind and coverage[k] >= coverage[kind] - AUTO_PLAUSIBLE
            } or None
        spacing = max(cfg.sample_spacing, cell)
        radii = None
        if kind == "rotational":
            radii = np.zeros(len(zs))
            for b in range(top + 1):
                radii[b] = radius[b] if radius[b] >= cfg.min_radius else radius[solid.min()] if b < solid.min() else 0
        beliefs[i] = Belief(
            i,
            pts,
            spacing,
            kind,
            axis,
            pts.min(0),
            pts.max(0),
            int(usable.sum()),
            radii,
            float(floor_z),
            cfg.slice_height,
            coverage,
            alternatives,
        )
    return beliefs


def _surface_samples(
    sections: list[tuple[int, np.ndarray]],
    xs: np.ndarray,
    ys: np.ndarray,
    zs: np.ndarray,
    stride: int,
    cfg: PriorConfig,
) -> np.ndarray:
    """[P, 3] samples of a believed solid's surface: each slice's boundary ring and the top slice's cap."""
    rows_per_slice = max(1, math.ceil(cfg.slice_height / cfg.sample_spacing))
    samples = []
    for b, section in sections:
        ring = _boundary_points(section, xs, ys, stride)
        for k in range(rows_per_slice):
            zr = zs[b] - cfg.slice_height / 2 + (k + 0.5) * cfg.slice_height / rows_per_slice
            samples.append(np.concatenate([ring, np.full((len(ring), 1), zr)], -1))
    b_top, top_section = sections[-1]
    cap = _fill_points(top_section, xs, ys, stride)
    samples.append(np.concatenate([cap, np.full((len(cap), 1), zs[b_top] + cfg.slice_height / 2)], -1))
    return np.concatenate(samples)


def _sections(
    kind: str,
    regions: list[np.ndarray],
    radius: np.ndarray,
    solid: np.ndarray,
    top: int,
    axis: np.ndarray,
    towards: np.ndarray,
    grid,
    min_radius: float,
    eyes_xy: np.ndarray | None = None,
) -> list:
    """Per height slice from the board to `top`, the believed cross-section of one object (a bool grid).

    rotational: the disc of the slice's radius about the axis; mirror: the hull's cross-section cut by its
    reflection through the plane through the axis that faces the cameras; central: cut by its reflection
    through the axis point (boxes and packs are centrally symmetric whatever their yaw); hull: the two-view
    hull's cross-section itself. Slices below the lowest solid one (hidden feet) take that slice's section.
    """
    gx, gy, xs, ys = grid
    lowest = int(solid.min())
    if kind == "box":
        return _box_sections(regions, radius, solid, top, grid, min_radius, eyes_xy)
    if kind == "prism":
        return _prism_sections(regions, radius, solid, top, axis, grid, min_radius)

    def index(px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cell = xs[1] - xs[0] if len(xs) > 1 else 1.0
        return (
            np.clip(np.round((px - xs[0]) / cell).astype(int), 0, len(xs) - 1),
            np.clip(np.round((py - ys[0]) / cell).astype(int), 0, len(ys) - 1),
        )

    def disc(b: int) -> np.ndarray | None:
        r = radius[b] if radius[b] >= min_radius else radius[lowest] if b < lowest else 0.0
        return (gx - axis[0]) ** 2 + (gy - axis[1]) ** 2 <= r * r if r > 0 else None

    out: list[tuple[int, np.ndarray]] = []
    for b in range(top + 1):
        d = disc(b)
        if d is None:
            continue
        if kind == "rotational":
            out.append((b, d))
            continue
        region = regions[max(b, lowest)]
        if kind == "mirror":
            depth = (gx - axis[0]) * towards[0] + (gy - axis[1]) * towards[1]
            mi, mj = index(gx - 2 * depth * towards[0], gy - 2 * depth * towards[1])
            section = region & region[mi, mj]
        elif kind == "central":
            mi, mj = index(2 * axis[0] - gx, 2 * axis[1] - gy)
            section = region & region[mi, mj]
        else:  # hull
            section = region.copy()
        out.append((b, section if section.any() else d))
    return out


def _largest_rectangle(mask: np.ndarray) -> tuple[int, int, int, int, int]:
    """(area, row0, row1, col0, col1) of the largest all-True axis-aligned rectangle of a 2D bool grid (inclusive)."""
    h, w = mask.shape
    heights = np.zeros(w, int)
    best = (0, 0, -1, 0, -1)
    for r in range(h):
        heights = np.where(mask[r], heights + 1, 0)
        if not heights.any():
            continue
        for left in np.flatnonzero(heights):
            run = np.minimum.accumulate(heights[left:])
            area = run * np.arange(1, len(run) + 1)
            k = int(area.argmax())
            if area[k] > best[0]:
                best = (int(area[k]), r - int(run[k]) + 1, r, int(left), int(left) + k)
    return best


def _rectangle_at(region: np.ndarray, theta: float, grid) -> tuple[int, np.ndarray | None]:
    """The largest rectangle inside a slice's region with its sides at yaw theta: (area in cells, its cells)."""
    gx, gy, xs, ys = grid
    ii, jj = np.nonzero(region)
    if len(ii) == 0:
        return 0, None
    cell = float(xs[1] - xs[0])
    c0 = np.array([xs[ii].mean(), ys[jj].mean()])
    cos, sin = math.cos(theta), math.sin(theta)
    px, py = xs[ii] - c0[0], ys[jj] - c0[1]
    u, v = cos * px + sin * py, -sin * px + cos * py  # the region's cells in the rectangle's frame
    us = np.arange(u.min(), u.max() + cell / 2, cell)
    vs = np.arange(v.min(), v.max() + cell / 2, cell)
    U, V = np.meshgrid(us, vs, indexing="ij")
    X, Y = c0[0] + cos * U - sin * V, c0[1] + sin * U + cos * V
    xi = np.round((X - xs[0]) / cell).astype(int)
    yj = np.round((Y - ys[0]) / cell).astype(int)
    ok = (xi >= 0) & (xi < len(xs)) & (yj >= 0) & (yj < len(ys))
    sampled = np.zeros(U.shape, bool)
    sampled[ok] = region[xi[ok], yj[ok]]
    area, r0, r1, k0, k1 = _largest_rectangle(sampled)
    if area == 0:
        return 0, None
    gu = cos * (gx - c0[0]) + sin * (gy - c0[1])
    gv = -sin * (gx - c0[0]) + cos * (gy - c0[1])
    half = cell / 2
    inside = (gu >= us[r0] - half) & (gu <= us[r1] + half) & (gv >= vs[k0] - half) & (gv <= vs[k1] + half)
    return area, inside & region


def _angular_span(cells_xy: np.ndarray, eye_xy: np.ndarray) -> float:
    """Radians the cells subtend seen from a camera's ground position (the width of their silhouette)."""
    a = np.arctan2(cells_xy[:, 1] - eye_xy[1], cells_xy[:, 0] - eye_xy[0])
    return float(a.max() - a.min()) if len(a) else 0.0


def _box_sections(regions, radius, solid, top, grid, min_radius: float, eyes_xy: np.ndarray | None = None) -> list:
    """A box or pack: per slice the largest rectangle inside the hull's cross-section, all at one yaw; slices
    below the lowest solid one take its rectangle. The yaw is the one whose rectangles on three slices through
    the object's height fill the silhouettes' width best from every camera (then the largest): in the long
    wedge a two-view hull leaves, the largest rectangle alone lies along the wedge, narrower than the object
    it came from. A rectangle is centrally symmetric, so the hidden back mirrors the seen front."""
    gx, gy, xs, ys = grid
    lowest = int(solid.min())
    probe = sorted({int(q) for q in np.quantile(solid, [0.25, 0.5, 0.75])})

    def score(theta: float) -> tuple[float, float]:
        fill, area = [], 0
        for b in probe:
            a, cells = _rectangle_at(regions[b], theta, grid)
            area += a
            if eyes_xy is None or cells is None:
                continue
            r_xy = np.stack([gx[cells], gy[cells]], -1)
            h_xy = np.stack([gx[regions[b]], gy[regions[b]]], -1)
            fill.append(min(_angular_span(r_xy, e) / max(_angular_span(h_xy, e), 1e-9) for e in eyes_xy))
        return (round(float(np.mean(fill)), 2) if fill else 0.0, area)

    scores = [score(math.radians(a)) for a in BOX_ANGLES_DEG]
    theta = math.radians(BOX_ANGLES_DEG[max(range(len(scores)), key=lambda k: scores[k])])
    out = []
    low_section = None
    for b in range(top + 1):
        if b < lowest:
            continue
        if radius[b] < min_radius and b > lowest:
            continue
        _, section = _rectangle_at(regions[b], theta, grid)
        if section is None or not section.any():
            continue
        if low_section is None:
            low_section = section
            out += [(k, section) for k in range(lowest)]
        out.append((b, section))
    return out


def _prism_sections(regions, radius, solid, top, axis, grid, min_radius: float) -> list:
    """An upright prism (a pack standing or lying, a can): one cross-section from the board to the top, the
    intersection of the hull's cross-sections over the object's height. Seen from above, a silhouette ray
    through the near bottom edge runs forward of the object as it rises and one through the far top edge
    runs behind it as it falls, so each slice of the two-view hull is the true section stretched along the
    rays by the object's height; the stretch is forward at the top and backward at the bottom, and their
    intersection is the section itself. A shape that narrows (a bottle's neck) gets its narrowest section.
    Forced only (not in AUTO_ORDER): on the hard dev scenes its belief F@1cm is 0.56 against the disc's 0.64 (the
    partly filled top slice and the horizontal carving shrink the intersection below the true section), and
    letting auto keep it where it fills more of the hull than the disc gained 0.006 there, within noise.
    `benchmarks/prior_hypotheses.py` measures it."""
    gx, gy, xs, ys = grid
    lowest = int(solid.min())
    rows = [b for b in range(lowest, top + 1) if radius[b] >= min_radius]
    section = np.logical_and.reduce([regions[b] for b in rows]) if rows else None
    if section is None or not section.any():
        return _sections("rotational", regions, radius, solid, top, axis, np.zeros(2), grid, min_radius)
    labels, count = ndimage.label(section)  # the piece around the axis (or the largest)
    if count > 1:
        ai = int(np.clip(np.round((axis[0] - xs[0]) / (xs[1] - xs[0])), 0, len(xs) - 1))
        aj = int(np.clip(np.round((axis[1] - ys[0]) / (ys[1] - ys[0])), 0, len(ys) - 1))
        keep = labels[ai, aj] or int(np.argmax(np.bincount(labels.ravel())[1:]) + 1)
        section = labels == keep
    return [(b, section) for b in range(top + 1)]


def _coverage(
    sections,
    zs: np.ndarray,
    slice_height: float,
    xs: np.ndarray,
    ys: np.ndarray,
    views: Views,
    instance_id: int,
    levels: int = 4,
    min_pixels: int = 50,
) -> float:
    """Share of instance_id's mask pixels that the believed sections' silhouette covers, in the view where it
    covers least (views showing fewer than `min_pixels` of it are left out; 1.0 if none shows enough)."""
    pts = []
    for b, section in sections:
        ii, jj = np.nonzero(section)
        for k in range(levels):
            z = zs[b] - slice_height / 2 + (k + 0.5) * slice_height / levels
            pts.append(np.stack([xs[ii], ys[jj], np.full(len(ii), z)], -1))
    if not pts:
        return 0.0
    pix, _, inside = project_points(torch.tensor(np.concatenate(pts), dtype=torch.float32), views.to("cpu"))
    W, H = views.size
    masks = views.masks.cpu().numpy()
    worst = 1.0
    for v in range(views.count):
        mask = masks[v] == instance_id
        if mask.sum() < min_pixels:
            continue
        ok = inside[v].numpy()
        col, row = pix[v, ok, 0].long().numpy(), pix[v, ok, 1].long().numpy()
        keep = (col >= 0) & (col < W) & (row >= 0) & (row < H)
        mark = np.zeros((H, W), bool)
        mark[row[keep], col[keep]] = True
        mark = ndimage.binary_dilation(mark, iterations=1)
        worst = min(worst, float((mark & mask).sum() / mask.sum()))
    return worst


def _touching(views: Views, ids: list[int], ring: int = 2) -> dict[int, list[list[int]]]:
    """Per instance and view, the ids whose masks touch its mask (within `ring` pixels): what may hide part of it."""
    masks = views.masks.cpu().numpy()
    out: dict[int, list[list[int]]] = {i: [] for i in ids}
    for v in range(len(masks)):
        for i in ids:
            own = masks[v] == i
            edge = ndimage.binary_dilation(own, iterations=ring) & ~own
            out[i].append([int(j) for j in np.unique(masks[v][edge]) if j not in (0, i)])
    return out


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
