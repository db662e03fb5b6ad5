"""Procedural textures for the hard split: stripes, a printed label, checks and mottled noise.

Uniformly coloured objects leave the photometric loss nothing but silhouettes; real packs and bottles
are printed. A texture is drawn from a seeded generator around a base colour and saved once as a PNG
in the cache (named by its content hash, written atomically, rewritten when it does not decode), for
`loadTexture`. The textured OBJ's coordinates (`collision.textured_obj_file`) wrap it around the object.
"""

from __future__ import annotations

import colorsys
import hashlib
import io
from pathlib import Path

import numpy as np
from PIL import Image

from dreamgrasp_env.objects.collision import _write_atomic, announce_once, cache_dir

TEXTURE_SIZE = 128
KINDS = ("stripes", "label", "checks", "noise")


def _rgb(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, s, v))


def procedural_texture(rng: np.random.Generator, kind: str | None = None, size: int = TEXTURE_SIZE) -> np.ndarray:
    """[size, size, 3] uint8: one of `KINDS` (drawn when None) in a base colour and one or two others."""
    kind = kind or KINDS[int(rng.integers(len(KINDS)))]
    if kind not in KINDS:
        raise ValueError(f"texture kind must be one of {KINDS}, got {kind!r}")
    hue = rng.uniform(0, 1)
    base = _rgb(hue, rng.uniform(0.5, 0.9), rng.uniform(0.55, 0.95))
    other = _rgb(hue + rng.uniform(0.25, 0.75), rng.uniform(0.2, 0.9), rng.uniform(0.3, 1.0))
    yy, xx = np.mgrid[0:size, 0:size] / size  # v (rows), u (columns) in [0, 1)
    if kind == "stripes":
        period = int(rng.integers(3, 9))
        coord = yy if rng.uniform() < 0.5 else xx
        t = (np.floor(coord * period * 2) % 2)[..., None]
        img = base * (1 - t) + other * t
    elif kind == "label":  # a band with blocks of "print" on it
        lo = rng.uniform(0.2, 0.45)
        hi = lo + rng.uniform(0.25, 0.4)
        band = ((yy > lo) & (yy < hi))[..., None]
        img = np.where(band, other, base)
        blocks = rng.uniform(size=(6, 12)) < 0.45
        cells = blocks[(np.clip((yy - lo) / (hi - lo), 0, 0.999) * 6).astype(int), (xx * 12).astype(int)]
        ink = (band[..., 0] & cells & ((yy * size) % 5 > 1))[..., None]
        img = np.where(ink, base * 0.35, img)
    elif kind == "checks":
        n = int(rng.integers(4, 10))
        t = ((np.floor(xx * n) + np.floor(yy * n)) % 2)[..., None]
        img = base * (1 - t) + other * t
    else:  # mottled noise: a few octaves of smooth random fields
        field = np.zeros((size, size))
        for octave, amp in ((4, 1.0), (8, 0.5), (16, 0.25)):
            coarse = rng.uniform(-1, 1, (octave, octave))
            up = np.kron(coarse, np.ones((size // octave, size // octave)))
            field += amp * up
        t = ((field - field.min()) / max(np.ptp(field), 1e-9))[..., None]
        img = base * (1 - t) + other * t
    return np.clip(np.round(img * 255), 0, 255).astype(np.uint8)


def texture_file(image: np.ndarray) -> Path:
    """The texture as `<cache>/texture_<hash>.png` (rewritten when missing or not a PNG of the right size)."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    key = hashlib.sha256(repr(image.shape).encode() + image.tobytes()).hexdigest()[:24]
    path = cache_dir() / f"texture_{key}.png"
    try:
        with Image.open(path) as im:
            if im.size == (image.shape[1], image.shape[0]):
                return path
    except (OSError, ValueError):
        pass
    announce_once("textures", "writing the hard split's textures as PNG files (once; cached in %s)", cache_dir())
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    _write_atomic(path, buf.getvalue())
    return path
