"""Which perceived instance the env's prompt names: `info["target"]`'s point or text -> an id in the agent's ids.

The retrieval env names its target as a person would (`dreamgrasp_env.envs.target`): `point` = (view, u, v), a
pixel on it, and `text`, "the <colour> <class>[ <where>]". With `obs_mode="rgb"` no simulator id comes with
them, so an agent resolves the prompt against what its own perception segmented (`SegmentedViews`: masks
with ids shared across the views, in the agent's id space) and, where it has one, its reconstruction.

`PointResolver`: the instance whose mask holds the pixel; on a border (background there) the nearest mask
within `radius` pixels. `TextResolver`: each instance scored by colour (the mean chromaticity of its masked
pixels named with the env's colour table, `colour_name`), class (the segmenter's shape label where it has
one) and, when the prompt says where, its place among the look-alikes (world position from the
reconstruction, else from the two views' masks). `ClipResolver`: the instance whose crop a CLIP model (a local
weights folder, `agents.perception.clip`) finds nearest the text. `IdResolver`: the simulator id, valid only
with masks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy import ndimage

from dreamgrasp_env.envs.target import COLOUR_HUES, colour_name, hue_distance, hue_saturation, parse

TARGET_BY = ("id", "point", "text", "clip")


class TargetUnresolved(ValueError):
    """The prompt names no instance perception found (one line saying why)."""


@dataclass
class SegmentedViews:
    """The views as the agent segmented them: masks [V,H,W] int (ids shared across views, 0 = background) in
    the agent's id space, the images and cameras, each id's shape label (NEUTRAL_LABEL where unknown) and the
    workspace box (lower[3], upper[3]) the objects stand in."""

    rgb: np.ndarray
    masks: np.ndarray
    K: np.ndarray
    cam2world: np.ndarray
    labels: dict[int, str] = field(default_factory=dict)
    workspace: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def ids(self) -> list[int]:
        return sorted(int(i) for i in np.unique(self.masks) if i > 0)


class TargetResolver(Protocol):
    """Segmented views (+ the reconstruction, if any) + the env's prompt -> the target's id in the agent's ids."""

    name: str

    def resolve(self, prompt: dict, views: SegmentedViews, scene=None) -> int: ...


class IdResolver:
    """The prompt's simulator id: right only where the agent's ids are the simulator's (obs_mode='rgb+masks')."""

    name = "id"

    def resolve(self, prompt: dict, views: SegmentedViews, scene=None) -> int:
        if "id" not in prompt:
            raise TargetUnresolved(
                "target_by='id' needs the simulator's id, which only obs_mode='rgb+masks' gives; "
                "with obs_mode='rgb' resolve the target by 'point' or 'text'"
            )
        return int(prompt["id"])


@dataclass
class PointResolver:
    """The instance under the prompt's pixel, or the nearest mask within `radius` pixels of it."""

    radius: float = 4.0
    name: str = "point"

    def resolve(self, prompt: dict, views: SegmentedViews, scene=None) -> int:
        point = prompt.get("point")
        if point is None:
            raise TargetUnresolved("the prompt has no point (the target shows in no view)")
        view, u, v = (int(x) for x in point)
        masks = np.asarray(views.masks)
        if not (0 <= view < len(masks) and 0 <= v < masks.shape[1] and 0 <= u < masks.shape[2]):
            raise TargetUnresolved(f"the prompt's point {list(point)} is outside the views {masks.shape}")
        m = masks[view]
        if m[v, u] > 0:
            return int(m[v, u])
        dist, (rows, cols) = ndimage.distance_transform_edt(m == 0, return_indices=True)
        if dist[v, u] > self.radius:
            raise TargetUnresolved(
                f"no perceived instance within {self.radius:g} px of the prompt's point {list(point)} "
                f"(nearest {dist[v, u]:.1f} px)"
            )
        return int(m[rows[v, u], cols[v, u]])


# Class words -> the shape families the segmenter's labels (`segmentation.guess_label`) name.
CLASS_FAMILY = {
    "wine glass": "wine glass",
    "bottle": "bottle",
    "beer bottle": "bottle",
    "cup": "cup",
    "mug": "mug",
    "toy": "toy",
    "duck": "toy",
    "cube": "toy",
    "cylinder": "toy",
    "prism": "toy",
    "teddy bear": "toy",
}


def family(words: str) -> str:
    return CLASS_FAMILY.get(words.strip().lower(), words.strip().lower())


# Widths across an object's top (m) that tell the classes apart where the top shows: a bottle's neck and cap
# (1.8-2.8 cm), a beer bottle's lip (3.2-3.6 cm), the rim of a cup, mug or wine glass (5 cm and more).
TOP_WIDTHS = {"bottle": (0.0, 0.030), "beer bottle": (0.030, 0.043), "wide": (0.043, 1.0)}
TOP_BAND = 0.015  # m below the top row over which the widest row is the top's width


def top_width(views: SegmentedViews, instance_id: int, xy: np.ndarray) -> float | None:
    """The width (m) of an instance's top where some view shows it unoccluded (no other instance right above
    it), from the pixel width and the instance's depth in that view; the median over such views, None if none."""
    masks = np.asarray(views.masks)
    z = float(views.workspace[0][2]) + 0.12 if views.workspace is not None else 0.35
    out = []
    for K, c2w, m in zip(views.K, views.cam2world, masks, strict=True):
        sel = m == instance_id
        if sel.sum() < 20:
            continue
        rows = np.flatnonzero(sel.any(1))
        r0 = int(rows[0])
        cols = np.flatnonzero(sel[r0])
        above = m[max(r0 - 3, 0) : r0, max(cols.min() - 2, 0) : cols.max() + 3]
        if r0 < 3 or ((above > 0) & (above != instance_id)).any():
            continue  # cut by the image border or another instance: not the top
        w2c = np.linalg.inv(np.asarray(c2w, dtype=float))
        depth = float((w2c[:3, :3] @ np.array([xy[0], xy[1], z]) + w2c[:3, 3])[2])
        band = max(2, int(round(TOP_BAND * K[0, 0] / max(depth, 0.05))))
        widths = [np.ptp(np.flatnonzero(sel[r])) + 1 for r in rows[:band] if sel[r].any()]
        out.append(max(widths) * depth / K[0, 0])
    return float(np.median(out)) if out else None


def top_score(want: str | None, width: float | None) -> float:
    """How well a top width fits the class family `want` (1 inside its range, falling off outside; 0.5 when the
    width or the class's range is unknown)."""
    if width is None or want is None:
        return 0.5
    key = want if want in ("bottle", "beer bottle") else "wide" if want in ("cup", "mug", "wine glass") else None
    if key is None:
        return 0.5
    lo, hi = TOP_WIDTHS[key]
    off = max(lo - width, width - hi, 0.0)
    return float(max(np.exp(-((off / 0.004) ** 2)), 0.1))


def instance_colour(rgb: np.ndarray, masks: np.ndarray, instance_id: int, dark: float = 12.0) -> tuple[str, float]:
    """(colour name, hue angle) of an instance: the mean chromaticity of its lit pixels in every view."""
    from agents.perception.segmentation import chromaticity

    sel = np.asarray(masks) == instance_id
    chroma, bright = chromaticity(np.asarray(rgb)[sel])
    lit = bright >= dark
    c = chroma[lit] if lit.any() else chroma
    mean = c.mean(0) if len(c) else np.full(3, 1 / 3)
    level = float(bright[lit].mean() / 255.0) if lit.any() else 0.0
    return colour_name(mean, brightness=level), hue_saturation(mean)[0]


def positions(views: SegmentedViews, scene=None, step: float = 0.01) -> dict[int, np.ndarray]:
    """World xy of each instance: its reconstruction's hull centre where `scene` has it, else the centre of the
    workspace points every view that shows the instance sees on it (the two-view hull of what shows)."""
    out: dict[int, np.ndarray] = {}
    if scene is not None:
        for i, inst in scene.instances.items():
            out[int(i)] = np.asarray(inst.hull.bounds, dtype=float).mean(0)[:2]
    missing = [i for i in views.ids if i not in out]
    if not missing:
        return out
    if views.workspace is None:
        for i in missing:  # no geometry at all: the image column as a stand-in for y (left in the image is +y)
            vs, _, us = np.nonzero(np.asarray(views.masks) == i)
            out[i] = np.array([0.0, -float(us.mean())])
        return out
    lo, hi = (np.asarray(x, dtype=float) for x in views.workspace)
    axes = [np.arange(a + step / 2, b, step) for a, b in zip(lo, hi, strict=True)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    labels = []
    for K, c2w, m in zip(views.K, views.cam2world, np.asarray(views.masks), strict=True):
        w2c = np.linalg.inv(np.asarray(c2w, dtype=float))
        cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
        z = np.maximum(cam[:, 2], 1e-6)
        u = np.floor(K[0, 0] * cam[:, 0] / z + K[0, 2]).astype(int)
        v = np.floor(K[1, 1] * cam[:, 1] / z + K[1, 2]).astype(int)
        inside = (cam[:, 2] > 0) & (u >= 0) & (v >= 0) & (u < m.shape[1]) & (v < m.shape[0])
        lab = np.zeros(len(pts), dtype=np.int64)
        lab[inside] = m[v[inside], u[inside]]
        labels.append(lab)
    labels = np.stack(labels)
    for i in missing:
        shows = [k for k in range(len(labels)) if (np.asarray(views.masks[k]) == i).any()]
        keep = np.all(labels[shows] == i, axis=0)
        if not keep.any():  # the views' cones miss each other: what any view sees on it, objects elsewhere
            keep = np.any(labels == i, axis=0) & np.all(labels > 0, axis=0)
        out[i] = pts[keep, :2].mean(0) if keep.any() else np.asarray(lo[:2] + hi[:2]) / 2
    return out


@dataclass
class TextResolver:
    """Scores every instance against "the <colour> <class>[ <where>]" (module docstring).

    Colour: 1 when the instance's colour name is the prompt's, else `colour_miss` times a fall-off in hue
    angle (so a colour on the other side of a name's border stays a runner-up). Class: 1 when the shape label
    names the prompt's family, `class_unknown` when the segmenter could not tell, `class_miss` when it named
    another. With a place word, the best-scoring look-alikes (within `tie` of the best) are ranked by world
    position: "on the left" the largest y, "at the back" the largest x, and so on.
    """

    colour_miss: float = 0.3
    hue_falloff_deg: float = 30.0
    class_unknown: float = 0.5
    class_miss: float = 0.1
    tie: float = 0.2  # with a place word: the look-alikes are those scoring at least this share of the best
    behind_m: float = 0.03  # a neighbour this much further back (x) cannot cut an instance's outline
    name: str = "text"

    def scores(self, prompt: dict, views: SegmentedViews, scene=None) -> dict[int, float]:
        from agents.perception.segmentation import NEUTRAL_LABEL, guess_label

        colour, words, _ = parse(str(prompt.get("text") or ""))
        want_words = words.strip().lower() if words else None
        want = family(words) if words else None
        xy = positions(views, scene)
        out = {}
        for i in views.ids:
            s = 1.0
            if colour is not None:
                name, hue = instance_colour(views.rgb, views.masks, i)
                if name != colour:
                    d = hue_distance(hue, COLOUR_HUES[colour]) if colour in COLOUR_HUES else 180.0
                    s *= self.colour_miss * float(np.exp(-((d / self.hue_falloff_deg) ** 2)))
            if want is not None:
                guess = views.labels.get(i, NEUTRAL_LABEL)
                if guess == NEUTRAL_LABEL:  # an outline touched only by what stands behind it is whole
                    behind = {j for j in views.ids if j != i and xy[j][0] > xy[i][0] + self.behind_m}
                    guess = guess_label(views.masks, i, behind)
                s *= (
                    self.class_unknown
                    if guess == NEUTRAL_LABEL
                    else (1.0 if family(guess) == want else self.class_miss)
                )
                s *= top_score(want_words if want == "bottle" else want, top_width(views, i, xy[i]))
            out[i] = s
        return out

    def resolve(self, prompt: dict, views: SegmentedViews, scene=None) -> int:
        if not prompt.get("text"):
            raise TargetUnresolved("the prompt has no text")
        return pick(self.scores(prompt, views, scene), str(prompt["text"]), self.tie, views, scene)


def pick(scores: dict[int, float], text: str, tie: float, views: SegmentedViews, scene=None) -> int:
    """The best-scoring instance (the lowest id of equals); with a place word in `text`, the look-alikes (scoring
    at least `tie` times the best) ranked by world position: "on the left" the largest y, "at the back" the
    largest x, "in the middle" the nearest their centre."""
    if not scores:
        raise TargetUnresolved("perception found no instance to match the prompt's text against")
    best = max(scores.values())
    _, _, where = parse(text)
    if where is None:
        return max(scores, key=lambda i: (scores[i], -i))
    group = [i for i, s in scores.items() if s >= tie * best]
    if len(group) == 1:
        return group[0]
    xy = positions(views, scene)
    key = {
        "left": lambda i: xy[i][1],
        "right": lambda i: -xy[i][1],
        "back": lambda i: xy[i][0],
        "front": lambda i: -xy[i][0],
    }.get(where)
    if key is None:  # "in the middle": nearest the look-alikes' centre
        centre = np.mean([xy[i] for i in group], axis=0)
        return min(group, key=lambda i: float(np.linalg.norm(xy[i] - centre)))
    return max(group, key=key)


@dataclass
class ClipResolver:
    """The instance whose crop CLIP finds nearest "a photo of <the colour and class words>" (`agents.perception.
    clip`: a local weights folder, the `[clip]` extra). Each instance is cropped in the view where it shows
    most; a place word ("on the left") is not CLIP's to judge from a crop: the look-alikes (a softmax share of
    at least `tie` of the best's over CLIP's logit scale) are ranked by position, as `TextResolver` does."""

    weights: str
    margin: float = 0.15  # of the crop's size, around the mask's bounding box
    tie: float = 0.5
    prefix: str = "a photo of "
    device: str = "cpu"
    name: str = "clip"

    def __post_init__(self) -> None:
        from agents.perception.clip import ClipScorer

        self.scorer = ClipScorer(self.weights, self.device)

    def phrase(self, text: str) -> str:
        """The prompt as CLIP reads it: the prefix, then the colour and class words (the place word left out)."""
        colour, words, _ = parse(text)
        said = " ".join(w for w in (colour, words) if w)
        return self.prefix + (f"the {said}" if said else text.strip())

    def similarities(self, prompt: dict, views: SegmentedViews) -> dict[int, float]:
        """Each instance's cosine similarity to the prompt's phrase."""
        from agents.perception.clip import instance_crops

        crops = instance_crops(views.rgb, views.masks, views.ids, self.margin)
        ids = sorted(crops)
        sims = self.scorer.similarities(self.phrase(str(prompt["text"])), [crops[i] for i in ids])
        return {i: float(s) for i, s in zip(ids, sims, strict=True)}

    def scores(self, prompt: dict, views: SegmentedViews, scene=None) -> dict[int, float]:
        """Each instance's softmax share over the scene's instances (CLIP's logit scale on the similarities)."""
        sims = self.similarities(prompt, views)
        if not sims:
            return {}
        z = self.scorer.logit_scale * np.array(list(sims.values()))
        p = np.exp(z - z.max())
        return {i: float(x) for i, x in zip(sims, p / p.sum(), strict=True)}

    def resolve(self, prompt: dict, views: SegmentedViews, scene=None) -> int:
        if not prompt.get("text"):
            raise TargetUnresolved("the prompt has no text")
        return pick(self.scores(prompt, views, scene), str(prompt["text"]), self.tie, views, scene)


def make_resolver(target_by: str, clip_weights: str | None = None) -> TargetResolver:
    """The resolver `target_by` names; "clip" loads the CLIP in the local folder `clip_weights`."""
    if target_by == "clip":
        if not clip_weights:
            raise ValueError("target_by='clip' needs clip_weights, a local CLIP folder in the Hugging Face layout")
        return ClipResolver(clip_weights)
    if target_by == "id":
        return IdResolver()
    if target_by == "point":
        return PointResolver()
    if target_by == "text":
        return TextResolver()
    raise ValueError(f"unknown target_by {target_by!r}; choose one of {', '.join(TARGET_BY)}")


def default_target_by(obs: dict, info: dict) -> str:
    """`id` where the prompt has the simulator's id (the env gives it only with masks), else `point` (the RGB
    setting), else `text` (a prompt that has only words, as `dreamgrasp rollout --target` gives)."""
    target = info.get("target", {})
    if "id" in target and ("masks" in obs or "rgb" not in obs):
        return "id"
    return "point" if target.get("point") is not None or not target.get("text") else "text"


def views_from_masks(obs: dict, info: dict, masks: np.ndarray) -> SegmentedViews:
    """SegmentedViews of the observation with the given shared-id masks, labelled by their silhouettes."""
    from agents.perception.segmentation import guess_label

    masks = np.asarray(masks).astype(np.int32)
    ids = sorted(int(i) for i in np.unique(masks) if i > 0)
    shelf = info.get("shelf") or {}
    ws = tuple(np.asarray(b, dtype=float) for b in shelf["interior_bounds"]) if "interior_bounds" in shelf else None
    return SegmentedViews(
        np.asarray(obs["rgb"]),
        masks,
        np.asarray(obs["intrinsic_cv"], dtype=float),
        np.asarray(obs["cam2world"], dtype=float),
        {i: guess_label(masks, i) for i in ids},
        ws,
    )


def segmented_views(perception, obs: dict, info: dict) -> SegmentedViews:
    """The views in the id space of `perception`'s scenes: the observation's masks where it has them, else
    what the perception itself segmented (its `segmented_views(obs, info)`), else the default RGB segmenter's
    (`perceive_views`, the ids `ReconPerception` keys its scenes by)."""
    if "masks" in obs:
        return views_from_masks(obs, info, obs["masks"])
    own = getattr(perception, "segmented_views", None)
    if callable(own):
        return own(obs, info)
    from agents.perception.segmentation import perceive_views

    return views_from_masks(obs, info, perceive_views(obs, info).masks)
