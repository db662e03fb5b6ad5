"""Cross-view association of instance masks whose ids are local to each view.

`associate(masks, rgb, K, cam2world, workspace)` matches every other view's instances to a reference
view's with the known cameras and gives matched instances the reference's id; an instance that only one
view shows keeps an id of its own. Two cues score a pair (a in the reference view, b in another):

- two-view hull agreement, epipolar: the share of a's pixels whose ray, inside the workspace, passes
  through b's mask in the other view, and the same from b's side: both are high only when each
  silhouette's epipolar extent (horizontal and vertical) holds the other's. Occlusion lowers one side's
  share (b's rays that pass behind an occluder in the reference view miss a), so the mean of the two
  scores the pair, and the better side must reach `min_share`;
- colour: the distance of the two masks' mean chromaticities (r, g, b over their sum), which shading
  does not change on a matte surface, against `colour_scale`.

Pairs are chosen by the Hungarian method on the combined score and kept above `min_score`. The result
depends on the masks' pixels, not on their ids: permuting a view's ids gives the same shared masks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from recon.views import Views, Workspace


@dataclass
class AssociationConfig:
    """How pairs are scored and kept."""

    samples: int = 96  # points per ray, evenly inside the workspace
    pixel_stride: int = 2  # every stride-th pixel (per axis) of each mask casts a ray
    colour_scale: float = 0.03  # chromaticity distance at which the colour factor is exp(-1/2)
    min_score: float = 0.1  # pairs scoring less stay apart
    min_share: float = 0.5  # the better side's hull share must reach this (a view that sees all of the instance)
    min_share_hidden: float = 0.0  # and the other side's must exceed this (a view may see only a sliver of it)
    # An unmatched instance touching (within fragment_gap pixels) the instance matched to a, with a's colour
    # (factor >= fragment_colour) and fragment_share of its rays on a, is a fragment of a's object.
    fragment_gap: int = 2
    fragment_share: float = 0.9
    fragment_colour: float = 0.8


@dataclass
class Association:
    """Shared-id masks [V,H,W] and, per view, the map from that view's input ids to the shared ids."""

    masks: np.ndarray
    mapping: list[dict[int, int]]
    scores: list[dict[tuple[int, int], float]]  # per other view: (reference id, its id) -> score of kept pairs


def _ray_hits(
    mask_from: np.ndarray, mask_to: np.ndarray, K_from, c2w_from, K_to, c2w_to, lower, upper, cfg: AssociationConfig
) -> tuple[np.ndarray, np.ndarray]:
    """(ids [P] of the sampled pixels of mask_from, hit [P, max id of mask_to + 1]: the ray lands on that id)."""
    H, W = mask_from.shape
    vv, uu = np.nonzero(mask_from > 0)
    area = np.bincount(mask_from[vv, uu])
    small = area[mask_from[vv, uu]] < 16 * cfg.pixel_stride**2  # a small instance casts a ray from every pixel
    keep = small | ((vv % cfg.pixel_stride == 0) & (uu % cfg.pixel_stride == 0))
    vv, uu = vv[keep], uu[keep]
    ids = mask_from[vv, uu]
    rays = (
        np.stack(
            [(uu + 0.5 - K_from[0, 2]) / K_from[0, 0], (vv + 0.5 - K_from[1, 2]) / K_from[1, 1], np.ones(len(uu))], -1
        )
        @ c2w_from[:3, :3].T
    )
    origin = c2w_from[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (lower - origin) / rays
        t1 = (upper - origin) / rays
    near = np.nanmax(np.where(np.isfinite(t0), np.minimum(t0, t1), -np.inf), axis=1)
    far = np.nanmin(np.where(np.isfinite(t1), np.maximum(t0, t1), np.inf), axis=1)
    near = np.maximum(near, 0.0)
    ok = far > near
    frac = (np.arange(cfg.samples) + 0.5) / cfg.samples
    t = near[:, None] + (far - near)[:, None] * frac[None, :]  # [P, S]
    pts = origin + rays[:, None, :] * t[..., None]
    w2c = np.linalg.inv(c2w_to)
    cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
    z = cam[..., 2]
    u = np.floor(K_to[0, 0] * cam[..., 0] / np.maximum(z, 1e-9) + K_to[0, 2]).astype(np.int64)
    v = np.floor(K_to[1, 1] * cam[..., 1] / np.maximum(z, 1e-9) + K_to[1, 2]).astype(np.int64)
    Ht, Wt = mask_to.shape
    inside = (z > 0) & (u >= 0) & (v >= 0) & (u < Wt) & (v < Ht) & ok[:, None]
    label = np.zeros(z.shape, dtype=np.int64)
    label[inside] = mask_to[v[inside], u[inside]]
    hit = np.zeros((len(ids), int(mask_to.max()) + 1), dtype=bool)
    rows = np.broadcast_to(np.arange(len(ids))[:, None], label.shape)
    hit[rows.ravel(), label.ravel()] = True
    return ids, hit


def _shares(ids: np.ndarray, hit: np.ndarray, from_ids: list[int], to_ids: list[int]) -> np.ndarray:
    """[len(from_ids), len(to_ids)] share of each from-instance's rays that land on each to-instance."""
    out = np.zeros((len(from_ids), len(to_ids)))
    for r, a in enumerate(from_ids):
        sel = hit[ids == a]
        if len(sel):
            out[r] = sel[:, to_ids].mean(0)
    return out


def mean_chromaticity(rgb: np.ndarray, mask: np.ndarray, ids: list[int]) -> np.ndarray:
    """[len(ids), 3] mean chromaticity of each id's pixels (dark pixels, whose chromaticity is noise, left out)."""
    x = np.asarray(rgb, dtype=np.float64)
    if x.max() <= 1.0 + 1e-6:
        x = x * 255.0
    s = x.sum(-1)
    chroma = x / np.maximum(s, 1e-6)[..., None]
    out = np.zeros((len(ids), 3))
    for k, i in enumerate(ids):
        sel = mask == i
        lit = sel & (s >= 36.0)
        out[k] = chroma[lit if lit.any() else sel].mean(0)
    return out


def pair_scores(masks, rgb, K, cam2world, workspace, ref: int, other: int, cfg: AssociationConfig):
    """(reference ids, other ids, score [A,B], hull shares from the reference [A,B], from the other [A,B],
    colour factor [A,B])."""
    ws = Workspace.from_any(workspace)
    lower, upper = ws.lower, ws.upper
    a_ids = [int(i) for i in np.unique(masks[ref]) if i > 0]
    b_ids = [int(i) for i in np.unique(masks[other]) if i > 0]
    if not a_ids or not b_ids:
        z = np.zeros((len(a_ids), len(b_ids)))
        return a_ids, b_ids, z, z, z, z
    ids, hit = _ray_hits(
        masks[ref], masks[other], K[ref], cam2world[ref], K[other], cam2world[other], lower, upper, cfg
    )
    share_ab = _shares(ids, hit, a_ids, b_ids)
    ids, hit = _ray_hits(
        masks[other], masks[ref], K[other], cam2world[other], K[ref], cam2world[ref], lower, upper, cfg
    )
    share_ba = _shares(ids, hit, b_ids, a_ids).T
    ca, cb = mean_chromaticity(rgb[ref], masks[ref], a_ids), mean_chromaticity(rgb[other], masks[other], b_ids)
    dist = np.linalg.norm(ca[:, None] - cb[None, :], axis=-1)
    colour = np.exp(-0.5 * (dist / cfg.colour_scale) ** 2)
    return a_ids, b_ids, 0.5 * (share_ab + share_ba) * colour, share_ab, share_ba, colour


def associate(
    masks,
    rgb,
    K,
    cam2world,
    workspace,
    reference: int = 0,
    config: AssociationConfig | None = None,
    keep_ids: bool = True,
) -> Association:
    """Masks with ids shared across views (the reference view's ids; new ids for instances it does not show).

    masks [V,H,W] int (0 = background, ids local to each view), rgb [V,H,W,3] (uint8, or float in 0..1),
    K [V,3,3], cam2world [V,4,4], workspace (lower[3], upper[3]) or a dict or
    `Workspace`: the box every object lies in.
    keep_ids: an unmatched instance keeps its input id when that id is free (False: always a new id).
    """
    cfg = config or AssociationConfig()
    masks = np.asarray(masks)
    rgb, K, cam2world = np.asarray(rgb), np.asarray(K, dtype=float), np.asarray(cam2world, dtype=float)
    if masks.ndim != 3 or rgb.shape[:3] != masks.shape or K.shape[0] != len(masks) or cam2world.shape[0] != len(masks):
        raise ValueError(
            f"associate: masks [V,H,W], rgb [V,H,W,3], K [V,3,3], cam2world [V,4,4] must agree; got "
            f"{masks.shape}, {rgb.shape}, {K.shape}, {cam2world.shape}"
        )
    if not 0 <= reference < len(masks):
        raise ValueError(f"associate: reference view {reference} is not one of the {len(masks)} views")
    if masks.size and masks.min() < 0:
        raise ValueError("associate: masks hold negative ids; 0 is background, instances are positive")
    out = np.zeros(masks.shape, dtype=np.int64)
    ref_ids = [int(i) for i in np.unique(masks[reference]) if i > 0]
    out[reference] = masks[reference]
    mapping: list[dict[int, int]] = [{} for _ in masks]
    mapping[reference] = {i: i for i in ref_ids}
    scores: list[dict[tuple[int, int], float]] = [{} for _ in masks]
    next_id = max(ref_ids, default=0) + 1
    used: set[int] = set()
    ref_merge: dict[int, int] = {}  # reference-view fragments -> the reference instance they are part of
    for v in range(len(masks)):
        if v == reference:
            continue
        a_ids, b_ids, score, sab, sba, colour = pair_scores(masks, rgb, K, cam2world, workspace, reference, v, cfg)
        if a_ids and b_ids:
            rows, cols = linear_sum_assignment(-score)
            for r, c in zip(rows, cols, strict=True):
                if (
                    score[r, c] >= cfg.min_score
                    and max(sab[r, c], sba[r, c]) >= cfg.min_share
                    and min(sab[r, c], sba[r, c]) > cfg.min_share_hidden
                ):
                    mapping[v][b_ids[c]] = a_ids[r]
                    scores[v][(a_ids[r], b_ids[c])] = float(score[r, c])
            matched = dict(mapping[v])  # this view's id -> reference id, before fragments join
            _join_fragments(masks[v], a_ids, b_ids, sba, colour, mapping[v], cfg)
            ref_fragments: dict[int, int] = {}  # reference fragment -> this view's instance it belongs to
            _join_fragments(masks[reference], b_ids, a_ids, sab.T, colour.T, ref_fragments, cfg, matched)
            for a, b in ref_fragments.items():
                ref_merge.setdefault(a, matched[b])
        # Instances the reference view does not show keep their input id where no other instance has it (so
        # consistent input ids pass through unchanged), else take a new one (in the order of their first pixel).
        rest = [i for i in b_ids if i not in mapping[v]]
        taken = set(ref_ids) | set(mapping[v].values()) | set(used)
        first = {i: int(np.flatnonzero((masks[v] == i).ravel())[0]) for i in rest}
        for i in sorted(rest, key=first.get):
            if keep_ids and i not in taken:
                mapping[v][i] = i
            else:
                while next_id in taken:
                    next_id += 1
                mapping[v][i] = next_id
            taken.add(mapping[v][i])
        used.update(mapping[v].values())
        lut = np.zeros(int(masks[v].max()) + 1, dtype=np.int64)
        for i, j in mapping[v].items():
            lut[i] = j
        out[v] = lut[masks[v]]
    for a, a2 in ref_merge.items():
        mapping[reference][a] = a2
        out[reference][masks[reference] == a] = a2
    return Association(out, mapping, scores)


def _join_fragments(
    mask: np.ndarray,
    a_ids: list[int],
    b_ids: list[int],
    share_b: np.ndarray,
    colour: np.ndarray,
    mapping: dict[int, int],
    cfg: AssociationConfig,
    partner: dict[int, int] | None = None,
) -> None:
    """An unmatched instance b of `mask` that touches the instance matched to some a, has a's colour, and whose
    rays nearly all land on a is a fragment of it (an over-segmented object): mapping[b] = a.

    share_b [A,B]: share of b's rays landing on a; `partner` (a -> its matched id in `mask`) defaults to the
    inverse of `mapping` (b -> a, which this fills)."""
    from scipy import ndimage

    partner = partner if partner is not None else {a: b for b, a in mapping.items()}
    taken = set(partner.values())
    for c, b in enumerate(b_ids):
        if b in mapping or b in taken:
            continue
        grown = ndimage.binary_dilation(mask == b, iterations=cfg.fragment_gap)
        best = None
        for r, a in enumerate(a_ids):
            if a not in partner or share_b[r, c] < cfg.fragment_share or colour[r, c] < cfg.fragment_colour:
                continue
            if (grown & (mask == partner[a])).any() and (best is None or share_b[r, c] > share_b[best[0], c]):
                best = (r, a)
        if best is not None:
            mapping[b] = best[1]


def associate_views(
    views, labels: dict[int, str], workspace, reference: int = 0, config: AssociationConfig | None = None
):
    """`associate` on `recon.views.Views` (what `reconstruct` calls): (Views with shared-id masks, their labels).

    A shared id takes the label its reference-view instance had; a new id the label of the instance it renames.
    """
    import torch

    masks = views.masks.cpu().numpy()
    result = associate(
        masks,
        views.rgb.cpu().numpy(),
        views.K.cpu().numpy().astype(float),
        views.cam2world.cpu().numpy().astype(float),
        (workspace.lower, workspace.upper),
        reference,
        config,
    )
    new_labels = {j: labels.get(i, "object") for i, j in result.mapping[reference].items()}
    for m in result.mapping:
        for i, j in m.items():
            new_labels.setdefault(j, labels.get(i, "object"))
    shared = Views(views.rgb, torch.from_numpy(result.masks).to(views.masks.device), views.K, views.cam2world)
    return shared, dict(sorted(new_labels.items()))
