"""How the retrieval env names its target the way a person would: a pixel on it, and words that pick it out.

`target_point` is a pixel of the target's visible part in one view: the maximum of the distance transform of
its visible mask (the point deepest inside what shows, never on an outline, and inside the object even where
the visible part is a crescent whose centroid is not), in the view where that depth is largest.

`describe` is a phrase, "the <colour> <class>[ <where>]": the class is the object's label, the colour the
name of its material's RGB in `COLOUR_TABLE` (`colour_name`); the spatial words "on the left", "on the
right", "at the back", "in front" are added only when another object shares class and colour, and say
where the target stands among those (left and right as the cameras see the shelf: +y is left).

The colour names are a fixed table, shared with perception (`agents.perception.target` names the mean
chromaticity of an instance's pixels with the same `colour_name`): a colour is named by the hue angle of its
chromaticity (r, g, b over their sum), which shading does not change, and by its saturation for the greys.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from scipy import ndimage

# name -> RGB in 0..1; the chromatic names are told apart by hue angle alone (nearest entry), the neutral ones
# (saturation below NEUTRAL_SATURATION) by brightness.
COLOUR_TABLE: dict[str, tuple[float, float, float]] = {
    "red": (0.85, 0.12, 0.12),
    "orange": (0.90, 0.50, 0.10),
    "yellow": (0.88, 0.82, 0.12),
    "green": (0.20, 0.75, 0.20),
    "cyan": (0.12, 0.75, 0.75),
    "blue": (0.15, 0.30, 0.88),
    "purple": (0.50, 0.18, 0.82),
    "pink": (0.88, 0.18, 0.62),
}
NEUTRAL_COLOURS = {"white": 0.75, "grey": 0.35, "black": 0.0}  # name -> lowest brightness (0..1) it covers
NEUTRAL_SATURATION = 0.06  # chromaticity distance from the white point below which a colour has no hue
SPATIAL_WORDS = {"left": "on the left", "right": "on the right", "back": "at the back", "front": "in front"}


def hue_saturation(rgb: Sequence[float] | np.ndarray) -> tuple[float, float]:
    """(hue angle in degrees, distance from the white point) of a colour's chromaticity (0..1 or 0..255)."""
    x = np.asarray(rgb, dtype=float)[:3]
    c = x / max(float(x.sum()), 1e-9) - 1.0 / 3.0
    # Two orthonormal axes of the plane r + g + b = 1 (red along the first).
    a = np.array([2.0, -1.0, -1.0]) / np.sqrt(6.0)
    b = np.array([0.0, 1.0, -1.0]) / np.sqrt(2.0)
    return float(np.degrees(np.arctan2(c @ b, c @ a)) % 360.0), float(np.linalg.norm(c))


COLOUR_HUES = {name: hue_saturation(rgb)[0] for name, rgb in COLOUR_TABLE.items()}


def hue_distance(a: float, b: float) -> float:
    """Angle between two hues, degrees in 0..180."""
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def colour_name(rgb: Sequence[float] | np.ndarray, brightness: float | None = None) -> str:
    """The table's name of a colour: rgb in 0..1 (a material) or 0..255 (pixels), three numbers.

    A colour near the white point is "white", "grey" or "black" by `brightness` (0..1; default: the rgb's mean,
    which for pixels in 0..255 is scaled down), any other the chromatic entry nearest in hue angle."""
    x = np.asarray(rgb, dtype=float)[:3]
    hue, sat = hue_saturation(x)
    if sat < NEUTRAL_SATURATION:
        level = float(x.mean() / (255.0 if x.max() > 1.0 else 1.0)) if brightness is None else brightness
        return next(n for n, lo in NEUTRAL_COLOURS.items() if level >= lo)
    return min(COLOUR_HUES, key=lambda n: hue_distance(hue, COLOUR_HUES[n]))


def target_point(masks: np.ndarray) -> tuple[int, int, int] | None:
    """(view, u, v) of the pixel deepest inside the target's visible mask (the middle of the deepest ridge where
    several tie); masks [V,H,W] bool. None if it shows nowhere. u is the column, v the row."""
    best: tuple[float, int, int, int] | None = None
    for view, m in enumerate(np.asarray(masks, dtype=bool)):
        if not m.any():
            continue
        depth = ndimage.distance_transform_edt(np.pad(m, 1))[1:-1, 1:-1]  # the image border is an outline too
        ridge = np.argwhere(depth >= depth.max() - 1e-9)  # a plateau (a long blob): the pixel nearest its middle
        v, u = ridge[int(np.argmin(np.linalg.norm(ridge - ridge.mean(0), axis=1)))]
        if best is None or depth[v, u] > best[0]:
            best = (float(depth[v, u]), view, int(u), int(v))
    return None if best is None else best[1:]


def spatial_word(target_xy: np.ndarray, others_xy: Sequence[np.ndarray]) -> str:
    """Where the target stands among look-alikes (world xy; x into the shelf, y to the left): the key of
    `SPATIAL_WORDS` along which it is extreme by the widest margin; "middle" when it is extreme along none."""
    t = np.asarray(target_xy, dtype=float)
    o = np.asarray(others_xy, dtype=float).reshape(-1, 2)
    margins = {
        "left": t[1] - o[:, 1].max(),
        "right": o[:, 1].min() - t[1],
        "back": t[0] - o[:, 0].max(),
        "front": o[:, 0].min() - t[0],
    }
    word, margin = max(margins.items(), key=lambda kv: kv[1])
    return word if margin > 0 else "middle"


def describe(target: int, labels: Mapping[int, str], colours: Mapping[int, str], xy: Mapping[int, np.ndarray]) -> str:
    """The phrase naming `target` among the objects (ids -> label, colour name, world xy) (module docstring)."""
    base = f"the {colours[target]} {labels[target]}"
    twins = [i for i in labels if i != target and labels[i] == labels[target] and colours[i] == colours[target]]
    if not twins:
        return base
    word = spatial_word(xy[target], [xy[i] for i in twins])
    return f"{base} {SPATIAL_WORDS.get(word, 'in the middle')}"


def parse(text: str) -> tuple[str | None, str, str | None]:
    """(colour name or None, class words, spatial key or None) of a phrase `describe` writes (a person's too:
    "the red cup", "red wine glass on the left"); the class is what is left once colour and place are taken."""
    words = text.strip().lower().rstrip(".").split()
    if words and words[0] in ("the", "a", "an"):
        words = words[1:]
    rest = " ".join(words)
    where = None
    for key, phrase in (*SPATIAL_WORDS.items(), ("middle", "in the middle")):
        if rest.endswith(" " + phrase) or rest == phrase:
            where, rest = key, rest[: -len(phrase)].strip()
            break
    words = rest.split()
    colour = None
    if words and (words[0] in COLOUR_TABLE or words[0] in NEUTRAL_COLOURS):
        colour, words = words[0], words[1:]
    return colour, " ".join(words), where
