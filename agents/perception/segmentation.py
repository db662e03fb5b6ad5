"""Instance masks from the two RGB images alone (`obs_mode="rgb"`): the `Segmenter` interface and its defaults.

A segmenter takes the views' RGB images with the known cameras and shelf and returns per-view instance
masks whose ids are local to each view (0 = background). `segment_observation` then matches the
instances across the views with `recon.association` (shared ids) and guesses a label for each.

`ShelfSegmenter` (the default, no weights): the shelf is known, so the empty compartment is rendered
from the known cameras with the same renderer (`EmptyShelf`); each flat-shaded shelf face's colour is
read off the observation itself (the median of that face's pixels: most of every face is unoccluded),
so the shelf's paint need not be known. Pixels that differ from the empty shelf in chromaticity or
brightness are foreground; the foreground is split into instances where the chromaticity (r, g, b over
their sum: shading scales a Lambertian surface's colour, it does not change its chromaticity) steps
between neighbouring pixels, and fragments of one colour that an occluder cuts apart are joined again.
`ForegroundComponents` is the trivial baseline: connected components of the same foreground.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from scipy import ndimage

NEUTRAL_LABEL = "an object"


class Segmenter(Protocol):
    """RGB views + known cameras + shelf -> per-view instance masks (ids local to each view)."""

    name: str

    def segment(self, rgb: np.ndarray, K: np.ndarray, cam2world: np.ndarray, shelf: dict) -> np.ndarray:
        """rgb [V,H,W,3] uint8, K [V,3,3], cam2world [V,4,4], shelf as `info["shelf"]` -> masks [V,H,W] int32."""
        ...


@dataclass
class SegmenterConfig:
    """Thresholds of the default segmenter (chromaticities sum to 1; brightness is the mean of r, g, b in 0..255)."""

    background_chroma: float = 0.02  # a pixel this far (L2 in chromaticity) from the empty shelf's is foreground
    background_log_brightness: float = 0.12  # or this far in log brightness
    edge_chroma: float = 0.012  # neighbours closer than this in chromaticity belong to one region
    dark: float = 12.0  # brightness below which chromaticity is noise: such pixels join any neighbour
    min_pixels: int = 12  # smaller regions join their most similar neighbour, or are dropped
    merge_chroma: float = 0.012  # fragments this close in mean chromaticity, with an occluder between, are joined
    occluder_fraction: float = 0.9  # share of the line between two fragments that must be foreground to join them
    open_iterations: int = 0  # binary opening of the foreground (0: none; the renderer does not antialias)
    # Printed surfaces (the hard split's stripes, checks, labels, mottled noise) split one object into many regions:
    region_k: float = 3.0  # Felzenszwalb's k: a region of n pixels joins a neighbour whose colour steps < k / n more
    texture_chroma: float = 0.03  # regions this close in mean chromaticity are one print colour (within a blob)
    texture_contacts: int = 3  # two print colours whose regions touch this often (and ...
    texture_share: float = 0.7  # ... at least this share of either colour's most frequent contacts) are one print
    sandwich_share: float = 0.5  # a region with one other directly above and below it in this share of columns joins it


def check_inputs(rgb: np.ndarray, K: np.ndarray, cam2world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The segmenters' inputs as arrays of the right shapes, or a one-line ValueError."""
    rgb, K, cam2world = np.asarray(rgb), np.asarray(K, dtype=float), np.asarray(cam2world, dtype=float)
    if rgb.ndim != 4 or rgb.shape[-1] != 3:
        raise ValueError(f"rgb must be [V,H,W,3], got shape {rgb.shape}")
    V = rgb.shape[0]
    if K.shape != (V, 3, 3) or cam2world.shape != (V, 4, 4):
        raise ValueError(f"K must be [V,3,3] and cam2world [V,4,4] for V={V} views, got {K.shape}, {cam2world.shape}")
    if rgb.dtype != np.uint8:
        if not np.all(np.isfinite(rgb)) or rgb.min() < 0 or rgb.max() > 255:
            raise ValueError("rgb must be uint8 (or numbers in 0..255)")
        rgb = np.round(rgb).astype(np.uint8)
    return rgb, K, cam2world


def chromaticity(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(chromaticity [...,3] = rgb / (r+g+b), brightness [...] = (r+g+b)/3) of uint8 or float rgb in 0..255."""
    x = rgb.astype(np.float64)
    s = x.sum(-1)
    return x / np.maximum(s, 1e-6)[..., None], s / 3.0


class EmptyShelf:
    """The empty compartment rendered from given cameras: which shelf face each pixel sees, and where objects can be.

    Built once per (shelf, cameras) in a private PyBullet client: the shelf's boxes (from `info["shelf"]`,
    painted white) on the ground plane, rendered with the env's TinyRenderer settings.
    """

    def __init__(self, shelf: dict, K: np.ndarray, cam2world: np.ndarray, size: tuple[int, int]) -> None:
        from dreamgrasp_env.sim.bullet import BulletSim
        from dreamgrasp_env.sim.camera import CameraConfig, render
        from dreamgrasp_env.sim.shelf import ShelfGeometry

        geometry = ShelfGeometry.from_dict(shelf)
        self.interior = np.asarray(geometry.interior_bounds, dtype=float)
        H, W = size
        sim = BulletSim()
        try:
            c = sim.client
            c.loadURDF("plane.urdf")
            for box in geometry.boxes:
                vis = c.createVisualShape(c.GEOM_BOX, halfExtents=box.half_extents, rgbaColor=(1, 1, 1, 1))
                c.createMultiBody(0.0, -1, vis, basePosition=box.center)
            faces, region = [], []
            for k, pose in zip(K, cam2world, strict=True):
                pose_t, k_t = tuple(map(tuple, pose)), tuple(map(tuple, k))
                cam = CameraConfig("empty", W, H, 60.0, cam2world_matrix=pose_t, K=k_t)
                img = render(c, cam)
                _, inverse = np.unique(
                    np.concatenate([img.body_ids[..., None], img.rgb.astype(np.int32)], -1).reshape(-1, 4),
                    axis=0,
                    return_inverse=True,
                )
                faces.append(inverse.reshape(H, W))
                region.append(self._inside(img.depth, k, pose, H, W))
        finally:
            sim.close()
        self.faces = np.stack(faces)  # [V,H,W] one id per (body, shaded face colour) of the empty render
        self.region = np.stack(region)  # [V,H,W] the ray reaches the compartment's inside: an object may show here

    def _inside(self, depth: np.ndarray, K: np.ndarray, pose: np.ndarray, H: int, W: int) -> np.ndarray:
        """Pixels whose empty-render surface point lies on the compartment's inner box (board, walls, back, top)."""
        v, u = np.mgrid[0:H, 0:W]
        x = (u + 0.5 - K[0, 2]) / K[0, 0] * depth
        y = (v + 0.5 - K[1, 2]) / K[1, 1] * depth
        pts = np.stack([x, y, depth], -1) @ pose[:3, :3].T + pose[:3, 3]
        lo, hi = self.interior
        tol = 0.004
        return (depth > 0) & np.all((pts >= lo - tol) & (pts <= hi + tol), axis=-1)

    def background(self, rgb: np.ndarray) -> np.ndarray:
        """The observation's empty-shelf colour per pixel [V,H,W,3]: each face's median observed colour."""
        out = np.zeros(rgb.shape, dtype=np.float64)
        for v in range(len(rgb)):
            faces, img = self.faces[v].ravel(), rgb[v].reshape(-1, 3).astype(np.float64)
            order = np.argsort(faces, kind="stable")
            bounds = np.flatnonzero(np.diff(faces[order])) + 1
            flat = out[v].reshape(-1, 3)
            for group in np.split(order, bounds):
                flat[group] = np.median(img[group], axis=0)
        return out


class _BackgroundCache:
    """One `EmptyShelf` per (shelf, cameras, image size): an agent's views do not move between decisions."""

    def __init__(self) -> None:
        self._key = None
        self._value: EmptyShelf | None = None

    def get(self, shelf: dict, K: np.ndarray, cam2world: np.ndarray, size: tuple[int, int]) -> EmptyShelf:
        key = (repr(shelf), K.round(6).tobytes(), cam2world.round(6).tobytes(), size)
        if key != self._key:
            self._value, self._key = EmptyShelf(shelf, K, cam2world, size), key
        return self._value


def foreground(rgb: np.ndarray, empty: EmptyShelf, cfg: SegmenterConfig) -> np.ndarray:
    """[V,H,W] bool: inside the compartment and unlike the empty shelf there."""
    chroma, bright = chromaticity(rgb)
    bg_chroma, bg_bright = chromaticity(empty.background(rgb))
    differs = np.linalg.norm(chroma - bg_chroma, axis=-1) > cfg.background_chroma
    differs |= np.abs(np.log(bright + 1.0) - np.log(bg_bright + 1.0)) > cfg.background_log_brightness
    fg = differs & empty.region
    if cfg.open_iterations > 0:
        fg = np.stack([ndimage.binary_opening(f, iterations=cfg.open_iterations) for f in fg])
    return fg


def _chroma_regions(chroma: np.ndarray, bright: np.ndarray, fg: np.ndarray, cfg: SegmenterConfig) -> np.ndarray:
    """Connected regions of `fg` where 4-neighbours differ by less than edge_chroma in chromaticity. [H,W] int32"""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    H, W = fg.shape
    index = np.full((H, W), -1, dtype=np.int64)
    index[fg] = np.arange(int(fg.sum()))
    dark = bright < cfg.dark
    rows, cols = [], []
    for dy, dx in ((0, 1), (1, 0)):
        a = (slice(0, H - dy), slice(0, W - dx))
        b = (slice(dy, H), slice(dx, W))
        both = fg[a] & fg[b]
        close = np.linalg.norm(chroma[a] - chroma[b], axis=-1) < cfg.edge_chroma
        link = both & (close | dark[a] | dark[b])
        rows.append(index[a][link])
        cols.append(index[b][link])
    n = int(fg.sum())
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    out = np.zeros((H, W), dtype=np.int32)
    out[fg] = comp + 1
    return out


def _relabel(labels: np.ndarray) -> np.ndarray:
    """Ids 1..n in order of first appearance (row-major), 0 kept."""
    ids = np.unique(labels[labels > 0])
    lut = np.zeros(int(labels.max()) + 1, dtype=np.int32)
    lut[ids] = np.arange(1, len(ids) + 1)
    return lut[labels]


def _region_means(labels: np.ndarray, chroma: np.ndarray, bright: np.ndarray, dark: float) -> dict[int, np.ndarray]:
    """Mean chromaticity of each region's pixels that are bright enough to have one (all pixels if none are)."""
    out = {}
    for i in np.unique(labels[labels > 0]):
        sel = labels == i
        lit = sel & (bright >= dark)
        out[int(i)] = chroma[lit if lit.any() else sel].mean(0)
    return out


def _absorb_small(labels: np.ndarray, chroma: np.ndarray, bright: np.ndarray, cfg: SegmenterConfig) -> np.ndarray:
    """Regions under min_pixels join the touching region of the nearest mean chromaticity, else are dropped."""
    labels = labels.copy()
    sizes = np.bincount(labels.ravel())
    means = _region_means(labels, chroma, bright, cfg.dark)
    for i in np.argsort(sizes):
        if i == 0 or sizes[i] == 0 or sizes[i] >= cfg.min_pixels:
            continue
        sel = labels == i
        ring = ndimage.binary_dilation(sel) & ~sel
        neighbours = [int(j) for j in np.unique(labels[ring]) if j > 0 and j != i]
        if neighbours:
            j = min(neighbours, key=lambda j: float(np.linalg.norm(means[j] - means[int(i)])))
            labels[sel] = j
            sizes[j] += sizes[i]
        else:
            labels[sel] = 0
        sizes[i] = 0
    return labels


def _adjacency(labels: np.ndarray) -> dict[tuple[int, int], int]:
    """Touching region pairs (a < b, 4-neighbours, background excluded) -> the length of their shared boundary."""
    n = int(labels.max()) + 1
    codes = []
    for a, b in ((labels[:, :-1], labels[:, 1:]), (labels[:-1, :], labels[1:, :])):
        m = (a != b) & (a > 0) & (b > 0)
        lo, hi = np.minimum(a[m], b[m]).astype(np.int64), np.maximum(a[m], b[m]).astype(np.int64)
        codes.append(lo * n + hi)
    pair, count = np.unique(np.concatenate(codes), return_counts=True)
    return {(int(c // n), int(c % n)): int(k) for c, k in zip(pair, count, strict=True)}


class _Groups:
    """Union-find over region ids, with the merged label image."""

    def __init__(self, n: int) -> None:
        self.parent = list(range(n))

    def root(self, i: int) -> int:
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def join(self, a: int, b: int) -> int:
        ra, rb = self.root(a), self.root(b)
        self.parent[rb] = ra
        return ra

    def apply(self, labels: np.ndarray) -> np.ndarray:
        return np.array([self.root(i) for i in range(len(self.parent))], dtype=labels.dtype)[labels]


def _felzenszwalb_merge(labels: np.ndarray, chroma: np.ndarray, bright: np.ndarray, cfg: SegmenterConfig) -> np.ndarray:
    """Felzenszwalb and Huttenlocher's criterion on the region graph: in order of the mean-chromaticity step between
    touching regions, two groups join when the step is within each group's own largest step plus region_k over its
    size. A mottled print (many small patches, small steps) grows into one region; two large plain objects do not
    join (their own steps are 0 and k / size is small)."""
    n = int(labels.max()) + 1
    means = _region_means(labels, chroma, bright, cfg.dark)
    size = np.bincount(labels.ravel(), minlength=n).astype(float)
    inner = np.zeros(n)
    groups = _Groups(n)
    edges = sorted((float(np.linalg.norm(means[a] - means[b])), a, b) for a, b in _adjacency(labels))
    for w, a, b in edges:
        ra, rb = groups.root(a), groups.root(b)
        if ra != rb and w <= min(inner[ra] + cfg.region_k / size[ra], inner[rb] + cfg.region_k / size[rb]):
            r = groups.join(ra, rb)
            size[r], inner[r] = size[ra] + size[rb], max(w, inner[ra], inner[rb])
    return groups.apply(labels)


def _print_colours(labels: np.ndarray, means: dict[int, np.ndarray], cfg: SegmenterConfig) -> dict[int, int]:
    """Region -> print colour: regions of one 8-connected blob within texture_chroma in mean chromaticity (chained)."""
    blob, _ = ndimage.label(labels > 0, structure=np.ones((3, 3)))
    ids = sorted(means)
    where = {i: int(blob[labels == i][0]) for i in ids}
    groups = _Groups(int(labels.max()) + 1)
    for k, a in enumerate(ids):
        for b in ids[k + 1 :]:
            if where[a] == where[b] and np.linalg.norm(means[a] - means[b]) < cfg.texture_chroma:
                groups.join(a, b)
    return {i: groups.root(i) for i in ids}


def _may_print(p: int, q: int, regions: Counter, bottom: dict[int, int]) -> bool:
    """Can colours p and q be one print? A print repeats both its colours (A B A B), or one colour lies on the
    other (a label on a bottle, the bottle's colour in pieces around it and reaching lower down the image). One
    region that reaches lowest, touching several pieces of another colour, is an occluder in front of the object
    it cuts apart (retrieval-4 seed 1011: a plain cup across the hidden plain target), not a print."""
    if min(regions[p], regions[q]) >= 2:
        return True
    single, pieces = (p, q) if regions[p] == 1 else (q, p)
    return bottom[pieces] > bottom[single]


def _texture_merge(labels: np.ndarray, chroma: np.ndarray, bright: np.ndarray, cfg: SegmenterConfig) -> np.ndarray:
    """Join the regions of two print colours that touch again and again (stripes, checks: A B A B; a label amid
    its bottle's pieces, `_may_print`); two objects that touch along one outline meet in one or two places, and a
    print's colour meets its partner more often than it meets a neighbouring object."""
    colour = _print_colours(labels, _region_means(labels, chroma, bright, cfg.dark), cfg)
    regions = Counter(colour.values())
    low = np.zeros(int(labels.max()) + 1, dtype=int)  # each region's lowest row in the image
    r, c = np.nonzero(labels)
    np.maximum.at(low, labels[r, c], r)
    bottom: dict[int, int] = {}
    for i, col in colour.items():
        bottom[col] = max(bottom.get(col, 0), int(low[i]))
    pairs = [(a, b, *sorted((colour[a], colour[b]))) for a, b in _adjacency(labels)]
    contacts: dict[tuple[int, int], int] = {}
    for _, _, p, q in pairs:
        if p != q and _may_print(p, q, regions, bottom):
            contacts[(p, q)] = contacts.get((p, q), 0) + 1
    most: dict[int, int] = {}
    for (p, q), k in contacts.items():
        most[p], most[q] = max(most.get(p, 0), k), max(most.get(q, 0), k)
    groups = _Groups(int(labels.max()) + 1)
    for a, b, p, q in pairs:
        k = contacts.get((p, q), 0)
        if p != q and k >= cfg.texture_contacts and k >= cfg.texture_share * max(most[p], most[q]):
            groups.join(a, b)
    return groups.apply(labels)


def _above_below(sel: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The labels directly above and below a region's top and bottom pixel, per column it covers (0 off the image)."""
    H = labels.shape[0]
    cols = np.flatnonzero(sel.any(0))
    top = sel[:, cols].argmax(0)
    bottom = H - 1 - sel[::-1, cols].argmax(0)
    above = np.where(top > 0, labels[np.maximum(top - 1, 0), cols], 0)
    below = np.where(bottom < H - 1, labels[np.minimum(bottom + 1, H - 1), cols], 0)
    return above, below


def _sandwich_merge(labels: np.ndarray, chroma: np.ndarray, bright: np.ndarray, cfg: SegmenterConfig) -> np.ndarray:
    """A region with one other region directly above and directly below it (a printed band on a bottle) is part of
    it: an object in front of another stands lower in the image, with the board or a nearer object below it. A
    region whose colour another region has (within merge_chroma) is a piece of an object cut apart by an occluder,
    which `_join_fragments` joins to its own (retrieval-4 seed 1041: a sliver of a cup seen past a bottle)."""
    labels = labels.copy()
    means = _region_means(labels, chroma, bright, cfg.dark)
    twins = {i for i in means for j in means if i != j and np.linalg.norm(means[i] - means[j]) < cfg.merge_chroma}
    changed = True
    while changed:
        changed = False
        for i in np.unique(labels[labels > 0]):
            if i in twins:
                continue
            sel = labels == i
            above, below = _above_below(sel, labels)
            both = (above == below) & (above > 0)
            if both.mean() >= cfg.sandwich_share:
                labels[sel] = np.bincount(above[both]).argmax()
                changed = True
                break
    return labels


def _join_fragments(labels: np.ndarray, chroma: np.ndarray, bright: np.ndarray, cfg: SegmenterConfig) -> np.ndarray:
    """Join regions of one colour when the straight line between their nearest pixels runs over foreground, or
    when both border the same other region (an occluder cut one object in two); two separate objects of one
    colour have background between them."""
    from scipy.spatial import cKDTree

    labels = labels.copy()
    means = _region_means(labels, chroma, bright, cfg.dark)
    ids = sorted(means)
    parent = {i: i for i in ids}

    def root(i: int) -> int:
        while parent[i] != i:
            i = parent[i]
        return i

    pix = {i: np.argwhere(labels == i) for i in ids}
    trees = {i: cKDTree(p) for i, p in pix.items()}
    fg = ndimage.binary_dilation(labels > 0)  # a line may graze the occluder's outline: one pixel of slack
    neighbours = {
        i: set(np.unique(labels[ndimage.binary_dilation(labels == i, iterations=2)]).tolist()) - {0, i} for i in ids
    }
    for a_k, a in enumerate(ids):
        for b in ids[a_k + 1 :]:
            if root(a) == root(b) or np.linalg.norm(means[a] - means[b]) >= cfg.merge_chroma:
                continue
            if neighbours[a] & neighbours[b]:  # both border one occluder (a stem hidden behind a bottle)
                parent[root(b)] = root(a)
                continue
            d, j = trees[b].query(pix[a])
            k = int(np.argmin(d))
            p, q = pix[a][k], pix[b][j[k]]
            steps = max(2, int(np.ceil(np.abs(q - p).max())) + 1)
            line = np.round(np.linspace(p, q, steps)).astype(int)
            if fg[line[:, 0], line[:, 1]].mean() >= cfg.occluder_fraction:
                parent[root(b)] = root(a)
    for i in ids:
        labels[labels == i] = root(i)
    return labels


class ShelfSegmenter:
    """The default segmenter: empty-shelf background, chromaticity edges, occluder-aware joining (module docstring)."""

    name = "shelf-colour"

    def __init__(self, config: SegmenterConfig | None = None) -> None:
        self.config = config or SegmenterConfig()
        self._empty = _BackgroundCache()

    def empty_shelf(self, rgb: np.ndarray, K: np.ndarray, cam2world: np.ndarray, shelf: dict) -> EmptyShelf:
        return self._empty.get(shelf, K, cam2world, rgb.shape[1:3])

    def foreground(self, rgb, K, cam2world, shelf: dict) -> np.ndarray:
        """[V,H,W] bool foreground of the views."""
        rgb, K, cam2world = check_inputs(rgb, K, cam2world)
        return foreground(rgb, self.empty_shelf(rgb, K, cam2world, shelf), self.config)

    def segment(self, rgb, K, cam2world, shelf: dict) -> np.ndarray:
        rgb, K, cam2world = check_inputs(rgb, K, cam2world)
        fg = foreground(rgb, self.empty_shelf(rgb, K, cam2world, shelf), self.config)
        chroma, bright = chromaticity(rgb)
        out = []
        for v in range(len(rgb)):
            labels = _chroma_regions(chroma[v], bright[v], fg[v], self.config)
            labels = _absorb_small(labels, chroma[v], bright[v], self.config)
            labels = _felzenszwalb_merge(labels, chroma[v], bright[v], self.config)
            labels = _texture_merge(labels, chroma[v], bright[v], self.config)
            labels = _sandwich_merge(labels, chroma[v], bright[v], self.config)
            labels = _join_fragments(labels, chroma[v], bright[v], self.config)
            out.append(_relabel(labels))
        return np.stack(out).astype(np.int32)


class ForegroundComponents(ShelfSegmenter):
    """The trivial baseline: each 8-connected component of the same foreground is one instance."""

    name = "foreground-components"

    def segment(self, rgb, K, cam2world, shelf: dict) -> np.ndarray:
        fg = self.foreground(rgb, K, cam2world, shelf)
        out = []
        for f in fg:
            labels, _ = ndimage.label(f, structure=np.ones((3, 3)))
            sizes = np.bincount(labels.ravel())
            labels[sizes[labels] < self.config.min_pixels] = 0
            out.append(_relabel(labels))
        return np.stack(out).astype(np.int32)


def match_instances(pred: np.ndarray, truth: np.ndarray) -> tuple[dict[int, int], dict[int, float]]:
    """Hungarian matching of one view's predicted instances to the true ones on IoU.

    pred, truth: [H,W] ids (0 = background). Returns (true id -> predicted id, true id -> IoU), every
    true instance in the second dict (0.0 when it got no predicted instance, or one it does not overlap).
    """
    from scipy.optimize import linear_sum_assignment

    t_ids = [int(i) for i in np.unique(truth) if i > 0]
    p_ids = [int(i) for i in np.unique(pred) if i > 0]
    ious = {i: 0.0 for i in t_ids}
    if not t_ids or not p_ids:
        return {}, ious
    joint = np.zeros((len(t_ids), len(p_ids)))
    t_index = np.zeros(int(truth.max()) + 1, dtype=int) - 1
    t_index[t_ids] = np.arange(len(t_ids))
    p_index = np.zeros(int(pred.max()) + 1, dtype=int) - 1
    p_index[p_ids] = np.arange(len(p_ids))
    both = (truth > 0) & (pred > 0)
    np.add.at(joint, (t_index[truth[both]], p_index[pred[both]]), 1)
    t_area = np.array([(truth == i).sum() for i in t_ids], dtype=float)
    p_area = np.array([(pred == i).sum() for i in p_ids], dtype=float)
    iou = joint / (t_area[:, None] + p_area[None, :] - joint)
    rows, cols = linear_sum_assignment(-iou)
    matched = {}
    for r, c in zip(rows, cols, strict=True):
        if iou[r, c] > 0:
            matched[t_ids[r]] = p_ids[c]
            ious[t_ids[r]] = float(iou[r, c])
    return matched, ious


# ---------------------------------------------------------------------------- labels without ground truth
def silhouette_features(mask: np.ndarray) -> dict[str, float]:
    """Shape of one silhouette [H,W] bool: height over width, solidity (area over its convex hull's), and the
    widths of its top quarter and of its narrowest row between 45 and 85 % of its height, over its width."""
    from skimage.morphology import convex_hull_image

    rows = np.flatnonzero(mask.any(1))
    widths = np.array([np.ptp(np.flatnonzero(mask[r])) + 1 for r in rows], dtype=float)
    h, w = len(rows), widths.max()
    waist = widths[int(0.45 * h) : int(0.85 * h)]
    return {
        "aspect": h / w,
        "solidity": float(mask.sum() / max(convex_hull_image(mask).sum(), 1)),
        "top": float(widths[: max(1, h // 4)].mean() / w),
        "waist": float((waist.min() if len(waist) else w) / w),
    }


def guess_label(masks: np.ndarray, instance_id: int, behind: frozenset[int] | set[int] = frozenset()) -> str:
    """A class guess from an instance's silhouette, or NEUTRAL_LABEL where the silhouette cannot tell.

    Uses the view where the instance shows most, and only when its mask touches no other instance (an
    occluder would cut its outline) except those in `behind` (known to stand further back: they cannot). A thin
    waist and a hollow outline: "wine glass"; squat and ragged: "toy"; tall with a narrow top: "bottle"; tall,
    straight and solid: "cup"; squat and solid: "mug"; anything else the neutral prompt.
    """
    areas = [(m == instance_id).sum() for m in masks]
    v = int(np.argmax(areas))
    sel = masks[v] == instance_id
    if areas[v] < 60:
        return NEUTRAL_LABEL
    ring = ndimage.binary_dilation(sel, iterations=2) & ~sel
    touching = set(np.unique(masks[v][ring]).tolist()) - {0}
    if touching - set(behind):
        return NEUTRAL_LABEL
    f = silhouette_features(sel)
    if f["solidity"] < 0.66 and f["waist"] < 0.25:
        return "wine glass"
    if f["solidity"] < 0.8 and f["aspect"] < 1.6:
        return "toy"
    if f["top"] < 0.7 and f["aspect"] >= 2.0 and f["solidity"] >= 0.8:
        return "bottle"
    if f["aspect"] >= 2.9 and f["top"] >= 0.85 and f["solidity"] >= 0.92:
        return "cup"
    if f["aspect"] < 2.1 and f["solidity"] >= 0.85:
        return "mug"
    return NEUTRAL_LABEL


@dataclass
class PerceivedViews:
    """What perception found in the RGB views: shared-id masks, a label per id, the segmenter's own masks."""

    masks: np.ndarray  # [V,H,W] int32, ids shared across views (0 = background)
    labels: dict[int, str]  # id -> class guess or NEUTRAL_LABEL
    per_view: np.ndarray  # [V,H,W] the segmenter's output, ids local to each view
    segmenter: str


def perceive_views(obs: dict, info: dict, segmenter: Segmenter | None = None) -> PerceivedViews:
    """Segment, associate and label the observation's RGB views. Reads the cameras and `info["shelf"]` (known to
    the agent), never the simulator's masks or `info["labels"]`."""
    from recon.association import associate

    if "shelf" not in info:
        raise ValueError("RGB-only perception needs the known shelf in info['shelf']")
    segmenter = segmenter or ShelfSegmenter()
    rgb, K, c2w = check_inputs(obs["rgb"], obs["intrinsic_cv"], obs["cam2world"])
    per_view = segmenter.segment(rgb, K, c2w, info["shelf"])
    shared = associate(per_view, rgb, K, c2w, np.asarray(info["shelf"]["interior_bounds"], dtype=float))
    masks = shared.masks.astype(np.int32)
    ids = sorted(int(i) for i in np.unique(masks) if i > 0)
    return PerceivedViews(masks, {i: guess_label(masks, i) for i in ids}, per_view, segmenter.name)
