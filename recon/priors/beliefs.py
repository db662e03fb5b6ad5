"""Believed solids for the built-in shelf prior (`recon.priors.shelf`): numpy geometry on a plane grid.

A symmetric solid is fitted to each instance's input silhouettes (`silhouette_beliefs`: the masks are
exact, and on uniformly coloured objects silhouettes are the only reliable depth cue), from facts
that hold on a shelf: objects rest on the board, stay inside the walls, and upright household objects
are mostly rotationally symmetric about a vertical axis or mirror-symmetric, so the seen front
predicts the back. Its surface is sampled (`Belief.points`) for the prior's renders, the
reconstruction's belief initialisation and the planners' alternative shapes.

The fit runs in three steps, each over one instance's data:
- `SliceRegions`: per height slice, the visual hull's cross-sections of the instance (strict, in-frame and
  generous) and each one's distance to its edge;
- `Profile`: the solid of revolution inside them (the vertical axis and a radius per slice);
- the kind's cross-sections (`_sections`: disc, mirror, central, box, prism, hull, or "auto"'s choice by
  silhouette coverage), sampled on their boundaries into a `Belief`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
import torch
import trimesh
from scipy import ndimage

from recon.config import PriorConfig
from recon.gaussians import project_points
from recon.views import Views, Workspace

SYMMETRIES = ("rotational", "mirror", "central", "box", "prism", "hull", "auto")
AUTO_ORDER = ("rotational", "box")  # "auto" keeps the solid of revolution while its silhouettes cover ...
AUTO_KEEP = 0.9  # ... this share of the object's mask pixels in every view, else the hypothesis that covers most
AUTO_PLAUSIBLE = 0.2  # a hypothesis not kept but covering within this of the kept one stays an alternative
# ... unless the box covers the masks all but fully and this much more than the solid of revolution: a pack or a
# flat bottle with its narrow side to the cameras, which a disc covers 0.95-0.99 of (hard dev seeds 0-5, 72
# instances: belief F@1cm 0.709 -> 0.746; easy dev seeds 0-3, 48: 0.930 -> 0.932; a mug's handle, which only the
# box covers, stays below the margin: `benchmarks/prior_hypotheses.py`).
AUTO_BOX_FULL = 0.99
AUTO_BOX_MARGIN = 0.01
BOX_ANGLES_DEG = tuple(range(0, 90, 5))  # the box hypothesis's yaw candidates (a rectangle repeats every 90)
FRAMED_KEEP = 0.7  # median ratio of the in-frame to the frame-tolerant largest circle for the in-frame region

Sections = list[tuple[int, np.ndarray]]  # (slice index from the board up, bool [nx, ny] cross-section) per slice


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


@dataclass
class Grid:
    """The plane cells (centres xs, ys) and height slices (centres zs, from the board up) beliefs are fitted on."""

    xs: np.ndarray
    ys: np.ndarray
    zs: np.ndarray
    cell: float
    slice_height: float

    @classmethod
    def over(cls, workspace: Workspace, floor_z: float, cfg: PriorConfig) -> Grid:
        cell = cfg.grid_cell
        xs = np.arange(workspace.lower[0] + cell / 2, workspace.upper[0], cell)
        ys = np.arange(workspace.lower[1] + cell / 2, workspace.upper[1], cell)
        zs = np.arange(floor_z + cfg.slice_height / 2, workspace.upper[2], cfg.slice_height)
        return cls(xs, ys, zs, cell, cfg.slice_height)

    @functools.cached_property
    def gx(self) -> np.ndarray:
        """[nx, ny] x of every cell."""
        return np.meshgrid(self.xs, self.ys, indexing="ij")[0]

    @functools.cached_property
    def gy(self) -> np.ndarray:
        """[nx, ny] y of every cell."""
        return np.meshgrid(self.xs, self.ys, indexing="ij")[1]


@dataclass
class SliceRegions:
    """One instance's visual-hull cross-sections per height slice (bottom up), and their edge distances (metres).

    strict: every view sees the instance there, or a frame edge or a neighbour that may hide it (prior.occlusion_aware);
    framed: every view sees the instance, inside its frame; loose (generous): every view sees some object and one
    sees the instance. `regions` and `framed_regions` are the strict and framed regions, the loose one on a slice
    where they are empty; the edge distances are those of the regions themselves.
    """

    regions: list[np.ndarray] = field(default_factory=list)
    framed_regions: list[np.ndarray] = field(default_factory=list)
    strict_edge: list[np.ndarray] = field(default_factory=list)
    framed_edge: list[np.ndarray] = field(default_factory=list)
    loose_edge: list[np.ndarray] = field(default_factory=list)

    def add(self, strict: np.ndarray, framed: np.ndarray, loose: np.ndarray, cell: float) -> None:
        """Append one slice's regions (bool [nx, ny]); the edge distances count the workspace's edge as outside."""
        self.regions.append(strict if strict.any() else loose)
        self.framed_regions.append(framed if framed.any() else loose)
        self.strict_edge.append(edge_distance(strict) * cell)
        self.framed_edge.append(edge_distance(framed) * cell)
        self.loose_edge.append(edge_distance(loose) * cell)


@dataclass
class Profile:
    """The solid of revolution fitted inside one instance's slices: what every kind's cross-sections are cut from.

    regions: per slice the hull cross-section the kinds other than rotational cut (in-frame where preferred);
    radius: per slice the distance from the axis to the region's edge (metres); towards: unit xy from the
    cameras' mean ground position to the axis (the mirror plane faces it); usable: slices whose cross-section
    held a circle of min_radius.
    """

    regions: list[np.ndarray]
    radius: np.ndarray
    axis: np.ndarray
    towards: np.ndarray
    usable: int
    min_radius: float

    @functools.cached_property
    def solid(self) -> np.ndarray:
        """Indices of the slices whose radius reaches min_radius."""
        return np.flatnonzero(self.radius >= self.min_radius)

    @property
    def lowest(self) -> int:
        return int(self.solid.min())

    @property
    def top(self) -> int:
        return int(self.solid.max())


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
    grid = Grid.over(workspace, floor_z, cfg)
    ids = sorted(int(i) for i in torch.unique(views.masks).tolist() if i > 0)
    slices = slice_regions(views, grid, ids, cfg)
    eyes_xy = views.cam2world[:, :3, 3].detach().cpu().numpy()[:, :2]
    beliefs: dict[int, Belief] = {}
    for i in ids:
        profile = fit_profile(slices[i], grid, eyes_xy.mean(0), cfg)
        if profile is not None:
            beliefs[i] = _belief(i, profile, grid, views, eyes_xy, floor_z, cfg)
    return beliefs


def slice_regions(views: Views, grid: Grid, ids: list[int], cfg: PriorConfig) -> dict[int, SliceRegions]:
    """Per instance, its hull cross-sections on every height slice (one projection of the plane per slice)."""
    slices = {i: SliceRegions() for i in ids}
    neighbours = _touching(views, ids) if cfg.occlusion_aware else None
    for z in grid.zs:
        lab = plane_labels(views, grid.xs, grid.ys, float(z))
        objects = (lab != 0).all(0)
        for i in ids:
            framed = (lab == i).all(0)  # every view sees i (inside every frame)
            strict = (lab == i) | (lab < 0)  # outside a view's frame counts as i
            if neighbours is not None:  # and so does a neighbour that may hide it
                strict = strict | np.stack([np.isin(lab[v], neighbours[i][v]) for v in range(len(lab))])
            strict = strict.all(0) & (lab == i).any(0)
            loose = objects & (lab == i).any(0)
            slices[i].add(strict, framed, loose, grid.cell)
    return slices


def _prefers_in_frame(slices: SliceRegions, cfg: PriorConfig) -> bool:
    """Whether to fit to the region inside every frame alone: yes unless a frame cuts the object's cross-sections
    (their largest circles shrink there). Past a view's frame edge the strict region runs on along the other view's
    rays, and its largest circle can sit out there (4 objects seed 5: a wine glass inside both frames got its axis
    12 cm off, beyond view 1's edge)."""
    framed_best = np.array([x.max() for x in slices.framed_edge])
    strict_best = np.array([x.max() for x in slices.strict_edge])
    ok = strict_best >= cfg.min_radius
    kept = float(np.quantile(framed_best[ok] / strict_best[ok], 0.75)) if ok.any() else 0.0
    return kept >= FRAMED_KEEP and (framed_best >= cfg.min_radius).sum() >= cfg.min_unoccluded_slices


def fit_profile(slices: SliceRegions, grid: Grid, camera_xy: np.ndarray, cfg: PriorConfig) -> Profile | None:
    """The solid of revolution inside one instance's slices (None when no slice holds a circle of min_radius).

    The axis is the weighted median of the slices' largest-circle centres in the strict (or in-frame) region,
    in the generous one when fewer than min_unoccluded_slices slices hold a circle there.
    """
    strict_edge, regions = slices.strict_edge, slices.regions  # per slice [nx, ny] (lists: stacking cost more)
    if _prefers_in_frame(slices, cfg):
        strict_edge, regions = slices.framed_edge, slices.framed_regions
    loose_edge = slices.loose_edge
    strict_best = np.array([x.max() for x in strict_edge])
    strict_ok = strict_best >= cfg.min_radius
    use_strict = strict_ok.sum() >= cfg.min_unoccluded_slices
    d = strict_edge if use_strict else loose_edge
    best = strict_best if use_strict else np.array([x.max() for x in loose_edge])
    usable = best >= cfg.min_radius
    if not usable.any():
        return None
    flat = np.array([x.argmax() for x in d])
    cx, cy = grid.xs[flat // len(grid.ys)], grid.ys[flat % len(grid.ys)]
    w = best * usable
    axis = np.array([_weighted_median(cx, w), _weighted_median(cy, w)])
    radius = _radius_about(axis, strict_edge, loose_edge, strict_ok.any(), grid, cfg.min_radius)
    if not (radius >= cfg.min_radius).any():
        return None
    towards = axis - camera_xy
    towards /= max(np.linalg.norm(towards), 1e-9)
    return Profile(regions, radius, axis, towards, int(usable.sum()), cfg.min_radius)


def _radius_about(
    axis: np.ndarray, strict_edge: list, loose_edge: list, any_strict: bool, grid: Grid, min_radius: float
) -> np.ndarray:
    """[Z] the distance from the axis to the strict region's edge per slice; on occluded slices (no circle of
    min_radius there) the generous region's, no wider than the object is elsewhere (all generous without any)."""
    ai = int(np.clip(np.round((axis[0] - grid.xs[0]) / grid.cell), 0, len(grid.xs) - 1))
    aj = int(np.clip(np.round((axis[1] - grid.ys[0]) / grid.cell), 0, len(grid.ys) - 1))
    radius = np.array([x[ai, aj] for x in strict_edge])
    loose_radius = np.array([x[ai, aj] for x in loose_edge])
    if not any_strict:
        return loose_radius
    return np.where(radius >= min_radius, radius, np.minimum(loose_radius, radius.max()))


def _choose_kind(
    profile: Profile, grid: Grid, views: Views, instance_id: int, eyes_xy: np.ndarray, cfg: PriorConfig
) -> tuple[str, dict[str, Sections], dict[str, float] | None]:
    """(kind, the cross-sections of every kind tried, their silhouette coverage for "auto", else None).

    "auto": the solid of revolution while its silhouettes cover what the views show of the object (AUTO_KEEP),
    unless the box covers it fully and clearly more (AUTO_BOX_FULL, AUTO_BOX_MARGIN); else the hypothesis that
    covers most.
    """
    if cfg.symmetry != "auto":
        return cfg.symmetry, {cfg.symmetry: _sections(cfg.symmetry, profile, grid, eyes_xy)}, None
    candidates, coverage = {}, {}
    for k in AUTO_ORDER:
        candidates[k] = _sections(k, profile, grid, eyes_xy)
        coverage[k] = _coverage(candidates[k], grid, views, instance_id)
        if k == "rotational" and coverage[k] > 1.0 - AUTO_BOX_MARGIN:  # no box can cover AUTO_BOX_MARGIN more
            return k, candidates, coverage
    kind = max(coverage, key=lambda k: (coverage[k], -AUTO_ORDER.index(k)))
    disc, box = coverage["rotational"], coverage["box"]
    if disc >= AUTO_KEEP:
        if box < AUTO_BOX_FULL or box - disc < AUTO_BOX_MARGIN:  # the disc explains the views: no alternative
            return "rotational", {"rotational": candidates["rotational"]}, {"rotational": disc}
        kind = "box"
    return kind, candidates, coverage


def _rotational_radii(profile: Profile, slices: int) -> np.ndarray:
    """[Z] the solid of revolution's radius per slice from the board up: hidden feet take the lowest solid slice's
    radius, non-solid slices above it 0."""
    radius, lowest = profile.radius, profile.lowest
    radii = np.zeros(slices)
    for b in range(profile.top + 1):
        radii[b] = radius[b] if radius[b] >= profile.min_radius else radius[lowest] if b < lowest else 0
    return radii


def _belief(
    instance_id: int,
    profile: Profile,
    grid: Grid,
    views: Views,
    eyes_xy: np.ndarray,
    floor_z: float,
    cfg: PriorConfig,
) -> Belief:
    """The believed solid of one instance: its kind's cross-sections sampled, and the plausible others'
    (what the two views could not rule out, for the planners)."""
    stride = max(1, round(cfg.sample_spacing / grid.cell))
    kind, candidates, coverage = _choose_kind(profile, grid, views, instance_id, eyes_xy, cfg)
    pts = _surface_samples(candidates[kind], grid, stride, cfg)
    alternatives = None
    if coverage is not None and len(coverage) > 1:
        alternatives = {
            k: _surface_samples(candidates[k], grid, stride, cfg)
            for k in candidates
            if k != kind and coverage[k] >= coverage[kind] - AUTO_PLAUSIBLE
        } or None
    return Belief(
        instance_id=instance_id,
        points=pts,
        spacing=max(cfg.sample_spacing, grid.cell),
        kind=kind,
        axis_xy=profile.axis,
        lower=pts.min(0),
        upper=pts.max(0),
        slices=profile.usable,
        radii=_rotational_radii(profile, len(grid.zs)) if kind == "rotational" else None,
        z0=float(floor_z),
        slice_height=cfg.slice_height,
        coverage=coverage,
        alternatives=alternatives,
    )


def _surface_samples(sections: Sections, grid: Grid, stride: int, cfg: PriorConfig) -> np.ndarray:
    """[P, 3] samples of a believed solid's surface: each slice's boundary ring and the top slice's cap."""
    xs, ys, zs = grid.xs, grid.ys, grid.zs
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


def _sections(kind: str, profile: Profile, grid: Grid, eyes_xy: np.ndarray | None = None) -> Sections:
    """Per height slice from the board to the top, the believed cross-section of one object (a bool grid).

    rotational: the disc of the slice's radius about the axis; mirror: the hull's cross-section cut by its
    reflection through the plane through the axis that faces the cameras; central: cut by its reflection
    through the axis point (boxes and packs are centrally symmetric whatever their yaw); hull: the two-view
    hull's cross-section itself. Slices below the lowest solid one (hidden feet) take that slice's section.
    """
    if kind == "box":
        return _box_sections(profile, grid, eyes_xy)
    if kind == "prism":
        return _prism_sections(profile, grid)
    gx, gy, xs, ys = grid.gx, grid.gy, grid.xs, grid.ys
    radius, axis, towards, lowest, min_radius = (
        profile.radius,
        profile.axis,
        profile.towards,
        profile.lowest,
        profile.min_radius,
    )

    def index(px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cell = xs[1] - xs[0] if len(xs) > 1 else 1.0
        return (
            np.clip(np.round((px - xs[0]) / cell).astype(int), 0, len(xs) - 1),
            np.clip(np.round((py - ys[0]) / cell).astype(int), 0, len(ys) - 1),
        )

    def disc(b: int) -> np.ndarray | None:
        r = radius[b] if radius[b] >= min_radius else radius[lowest] if b < lowest else 0.0
        return (gx - axis[0]) ** 2 + (gy - axis[1]) ** 2 <= r * r if r > 0 else None

    out: Sections = []
    for b in range(profile.top + 1):
        d = disc(b)
        if d is None:
            continue
        if kind == "rotational":
            out.append((b, d))
            continue
        region = profile.regions[max(b, lowest)]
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


def _rectangle_at(region: np.ndarray, theta: float, grid: Grid) -> tuple[int, np.ndarray | None]:
    """The largest rectangle inside a slice's region with its sides at yaw theta: (area in cells, its cells)."""
    gx, gy, xs, ys = grid.gx, grid.gy, grid.xs, grid.ys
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


def _box_sections(profile: Profile, grid: Grid, eyes_xy: np.ndarray | None = None) -> Sections:
    """A box or pack: per slice the largest rectangle inside the hull's cross-section, all at one yaw; slices
    below the lowest solid one take its rectangle. The yaw is the one whose rectangles on three slices through
    the object's height fill the silhouettes' width best from every camera (then the largest): in the long
    wedge a two-view hull leaves, the largest rectangle alone lies along the wedge, narrower than the object
    it came from. A rectangle is centrally symmetric, so the hidden back mirrors the seen front."""
    gx, gy = grid.gx, grid.gy
    regions, radius, lowest = profile.regions, profile.radius, profile.lowest
    probe = sorted({int(q) for q in np.quantile(profile.solid, [0.25, 0.5, 0.75])})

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
    for b in range(profile.top + 1):
        if b < lowest:
            continue
        if radius[b] < profile.min_radius and b > lowest:
            continue
        _, section = _rectangle_at(regions[b], theta, grid)
        if section is None or not section.any():
            continue
        if low_section is None:
            low_section = section
            out += [(k, section) for k in range(lowest)]
        out.append((b, section))
    return out


def _prism_sections(profile: Profile, grid: Grid) -> Sections:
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
    xs, ys = grid.xs, grid.ys
    regions, radius, axis, lowest, top = profile.regions, profile.radius, profile.axis, profile.lowest, profile.top
    rows = [b for b in range(lowest, top + 1) if radius[b] >= profile.min_radius]
    section = np.logical_and.reduce([regions[b] for b in rows]) if rows else None
    if section is None or not section.any():
        return _sections("rotational", profile, grid)
    labels, count = ndimage.label(section)  # the piece around the axis (or the largest)
    if count > 1:
        ai = int(np.clip(np.round((axis[0] - xs[0]) / (xs[1] - xs[0])), 0, len(xs) - 1))
        aj = int(np.clip(np.round((axis[1] - ys[0]) / (ys[1] - ys[0])), 0, len(ys) - 1))
        keep = labels[ai, aj] or int(np.argmax(np.bincount(labels.ravel())[1:]) + 1)
        section = labels == keep
    return [(b, section) for b in range(top + 1)]


def _coverage(
    sections: Sections, grid: Grid, views: Views, instance_id: int, levels: int = 4, min_pixels: int = 50
) -> float:
    """Share of instance_id's mask pixels that the believed sections' silhouette covers, in the view where it
    covers least (views showing fewer than `min_pixels` of it are left out; 1.0 if none shows enough)."""
    xs, ys, zs, slice_height = grid.xs, grid.ys, grid.zs, grid.slice_height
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
