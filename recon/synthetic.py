"""Synthetic posed views of coloured primitives, ray-cast exactly: a recon test bed without a simulator."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from recon.cameras import look_at_viewmat


@dataclass
class Primitive:
    """Sphere (size = radius), axis-aligned box (size = half extents) or vertical cylinder (radius, half height)."""

    kind: str
    centre: tuple[float, float, float]
    size: tuple[float, ...]
    color: tuple[float, float, float]


def _intersect(kind: str, centre: np.ndarray, size, origin: np.ndarray, dirs: np.ndarray):
    """Ray hits -> (t [R], normal [R,3]); t = inf where the ray misses."""
    o = origin - centre
    R = dirs.shape[0]
    t = np.full(R, np.inf)
    normal = np.zeros((R, 3))
    if kind == "sphere":
        r = size[0]
        b = dirs @ o
        c = o @ o - r * r
        disc = b * b - c
        hit = disc >= 0
        th = -b - np.sqrt(np.where(hit, disc, 0))
        hit &= th > 0
        t[hit] = th[hit]
        normal[hit] = (o + th[hit, None] * dirs[hit]) / r
    elif kind == "box":
        h = np.asarray(size)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-h - o) / dirs, (h - o) / dirs
        tmin, tmax = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
        hit = (tmax >= tmin) & (tmin > 0)
        t[hit] = tmin[hit]
        p = o + tmin[:, None] * dirs
        axis = np.argmax(np.abs(p) / h, axis=1)
        normal[np.arange(R), axis] = np.sign(p[np.arange(R), axis])
        normal[~hit] = 0
    elif kind == "cylinder":
        r, hz = size
        a = dirs[:, 0] ** 2 + dirs[:, 1] ** 2
        b = 2 * (o[0] * dirs[:, 0] + o[1] * dirs[:, 1])
        c = o[0] ** 2 + o[1] ** 2 - r * r
        disc = b * b - 4 * a * c
        ok = (disc >= 0) & (a > 1e-12)
        ts = (-b - np.sqrt(np.where(ok, disc, 0))) / np.where(a > 1e-12, 2 * a, 1)
        z = o[2] + ts * dirs[:, 2]
        side = ok & (ts > 0) & (np.abs(z) <= hz)
        t[side] = ts[side]
        p = o + ts[:, None] * dirs
        normal[side] = np.stack([p[side, 0], p[side, 1], np.zeros(side.sum())], 1) / r
        for sign in (1.0, -1.0):
            with np.errstate(divide="ignore", invalid="ignore"):
                tc = (sign * hz - o[2]) / dirs[:, 2]
            pc = o + tc[:, None] * dirs
            cap = (tc > 0) & (pc[:, 0] ** 2 + pc[:, 1] ** 2 <= r * r) & (tc < t)
            t[cap] = tc[cap]
            normal[cap] = [0, 0, sign]
    else:
        raise ValueError(f"unknown primitive {kind!r}")
    return t, normal


def camera_intrinsics(size: int, fov_deg: float) -> np.ndarray:
    f = 0.5 * size / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0, size / 2], [0, f, size / 2], [0, 0, 1.0]])


def render_primitives(primitives: list[Primitive], K: np.ndarray, cam2world: np.ndarray, width: int, height: int):
    """-> rgb [H,W,3] float in [0,1] (black background), instance ids [H,W] (1-based), depth [H,W] (0 = none)."""
    j, i = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    rays = np.stack([(j - K[0, 2]) / K[0, 0], (i - K[1, 2]) / K[1, 1], np.ones_like(j)], -1).reshape(-1, 3)
    dirs_cam = rays / np.linalg.norm(rays, axis=1, keepdims=True)
    dirs = dirs_cam @ cam2world[:3, :3].T
    origin = cam2world[:3, 3]
    best = np.full(len(dirs), np.inf)
    ids = np.zeros(len(dirs), dtype=np.int64)
    rgb = np.zeros((len(dirs), 3))
    light = np.array([-0.3, -0.5, 1.0]) / np.linalg.norm([-0.3, -0.5, 1.0])
    for k, prim in enumerate(primitives, start=1):
        t, n = _intersect(prim.kind, np.asarray(prim.centre, float), prim.size, origin, dirs)
        closer = t < best
        best[closer] = t[closer]
        ids[closer] = k
        shade = 0.55 + 0.45 * np.clip(n[closer] @ light, 0, 1)
        rgb[closer] = np.asarray(prim.color)[None] * shade[:, None]
    depth = np.where(np.isfinite(best), best * rays[:, 2] / np.linalg.norm(rays, axis=1), 0.0)
    return rgb.reshape(height, width, 3), ids.reshape(height, width), depth.reshape(height, width)


# A shelf-like layout: two front cameras as in the env, a workspace box above a board at z = 0.16.
SHELF_WORKSPACE = {"lower": [0.5, -0.3, 0.16], "upper": [0.9, 0.3, 0.45]}
FRONT_EYES = ((0.14, 0.18, 0.48), (0.14, -0.18, 0.48))
FRONT_TARGET = (0.70, 0.0, 0.30)


def front_views(primitives: list[Primitive], size: int = 128, fov_deg: float = 68.0, eyes=FRONT_EYES):
    """Two front views of `primitives` -> dict(rgb [V,H,W,3], masks, depth, K, cam2world)."""
    K = camera_intrinsics(size, fov_deg)
    out = {"rgb": [], "masks": [], "depth": [], "K": [], "cam2world": []}
    for eye in eyes:
        c2w = np.linalg.inv(look_at_viewmat(np.asarray(eye), np.asarray(FRONT_TARGET)))
        rgb, ids, depth = render_primitives(primitives, K, c2w, size, size)
        for key, value in (("rgb", rgb), ("masks", ids), ("depth", depth), ("K", K), ("cam2world", c2w)):
            out[key].append(value)
    return {k: np.stack(v) for k, v in out.items()}


def demo_primitives() -> list[Primitive]:
    """Three objects on the board: a red sphere, a green box, a blue cylinder."""
    return [
        Primitive("sphere", (0.70, 0.09, 0.205), (0.045,), (0.85, 0.15, 0.1)),
        Primitive("box", (0.74, -0.07, 0.21), (0.035, 0.03, 0.05), (0.15, 0.75, 0.2)),
        Primitive("cylinder", (0.62, -0.005, 0.215), (0.03, 0.055), (0.15, 0.3, 0.85)),
    ]
