"""Procedural TablewareNet-like objects (after T2SQNet), revolved from (radius, height) profiles.

Every mesh is watertight, z up, standing on z = 0. Cups, mugs and glasses are hollow: the open
cavity is what makes concave regions hard for reconstruction, and it must be reproducible.
Parameter ranges are T2SQNet's TablewareNet ranges, in metres, with the widths capped so that every
instance fits a Panda hand, as a lab picks objects its gripper can hold: the hand opens 8 cm and a
grasp keeps 1 cm spare (`agents.grasps.GraspConfig.width_margin`), so a body, bowl or cup is at most
6.6 cm across somewhere a front or side approach can reach (radius <= 3.3 cm; cups and glasses,
which taper, <= 3.4 and 3.6 cm at the rim). TablewareNet's mugs go to 10 cm across: only their 4 mm rim
could be pinched, from above, which the 30 cm compartment leaves no room for.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import trimesh

SECTIONS = 40
WALL = 0.004
MAX_HEIGHT = 0.26


def _revolve(profile: list[tuple[float, float]]) -> trimesh.Trimesh:
    """Revolve a closed profile that starts and ends on the axis (r = 0) into a watertight solid."""
    pts = np.asarray(profile, dtype=float)
    if pts[0, 0] != 0.0 or pts[-1, 0] != 0.0:
        raise ValueError("a revolved profile must start and end on the axis")
    mesh = trimesh.creation.revolve(pts, sections=SECTIONS)
    mesh.merge_vertices()
    mesh.fix_normals()
    return mesh


def _curve(r0: float, z0: float, r1: float, z1: float, n: int = 6, bulge: float = 0.0) -> list[tuple[float, float]]:
    """Points from (r0, z0) to (r1, z1), excluding the start, bowed outward by `bulge`."""
    t = np.linspace(0.0, 1.0, n + 1)[1:]
    r = r0 + (r1 - r0) * np.sin(t * np.pi / 2) + bulge * np.sin(t * np.pi)
    z = z0 + (z1 - z0) * t
    return list(zip(r, z, strict=True))


def wine_glass(rng: np.random.Generator) -> trimesh.Trimesh:
    cup_r = rng.uniform(0.028, 0.036)
    height = rng.uniform(0.155, 0.264)
    cup_h = height * rng.uniform(0.4, 0.6)
    stem_h = height - cup_h
    base_r = min(cup_r * rng.uniform(0.7, 0.95), 0.05)
    stem_r = 0.0045
    base_t = 0.006
    outer = [(0.0, 0.0), (base_r, 0.0), (base_r, base_t * 0.5), (stem_r * 1.6, base_t), (stem_r, base_t * 2)]
    outer += [(stem_r, stem_h)]
    outer += _curve(stem_r, stem_h, cup_r, height, n=8, bulge=cup_r * 0.15)
    inner_top = (cup_r - WALL, height)
    inner = [inner_top]
    # Inner bowl, back down to the axis a wall above the stem's top.
    for r, z in reversed(_curve(0.0, stem_h + WALL * 2, cup_r - WALL, height, n=8, bulge=cup_r * 0.15)[:-1]):
        inner.append((r, z))
    inner.append((0.0, stem_h + WALL * 2))
    return _revolve(outer + inner)


def bottle(rng: np.random.Generator) -> trimesh.Trimesh:
    body_r = rng.uniform(0.026, 0.033)
    body_h = rng.uniform(0.10, 0.23)
    neck_h = rng.uniform(0.03, 0.05)
    top_r = rng.uniform(0.008, 0.012)
    shoulder_h = min(body_r * 1.1, 0.05)
    body_h = min(body_h, MAX_HEIGHT - shoulder_h - neck_h)  # fits the 0.30 m compartment with room to lift
    profile = [(0.0, 0.0), (body_r, 0.0), (body_r, body_h)]
    profile += [(r, z) for r, z in _curve(body_r, body_h, top_r * 1.3, body_h + shoulder_h, n=6)]
    z_top = body_h + shoulder_h + neck_h
    profile += [(top_r, body_h + shoulder_h + 0.005), (top_r, z_top - 0.004), (top_r * 1.15, z_top - 0.004)]
    profile += [(top_r * 1.15, z_top), (0.0, z_top)]
    return _revolve(profile)


def beer_bottle(rng: np.random.Generator) -> trimesh.Trimesh:
    body_r = rng.uniform(0.025, 0.033)
    height = rng.uniform(0.12, 0.19)
    top_r = rng.uniform(0.014, 0.016)
    body_h = height * 0.55
    profile = [(0.0, 0.0), (body_r, 0.0), (body_r, body_h)]
    profile += _curve(body_r, body_h, top_r, height * 0.85, n=8)
    profile += [(top_r, height - 0.006), (top_r + 0.002, height - 0.004), (top_r + 0.002, height), (0.0, height)]
    return _revolve(profile)


def cup(rng: np.random.Generator) -> trimesh.Trimesh:
    top_r = rng.uniform(0.025, 0.034)
    height = rng.uniform(0.05, 0.22)
    bottom_r = top_r * rng.uniform(0.7, 1.0)
    bottom_t = 0.006
    return _revolve(
        [
            (0.0, 0.0),
            (bottom_r, 0.0),
            (top_r, height),
            (top_r - WALL, height),
            (bottom_r - WALL, bottom_t),
            (0.0, bottom_t),
        ]
    )


def mug(rng: np.random.Generator) -> trimesh.Trimesh:
    radius = rng.uniform(0.025, 0.033)
    height = rng.uniform(0.08, 0.12)
    body = _revolve(
        [
            (0.0, 0.0),
            (radius, 0.0),
            (radius, height),
            (radius - WALL * 1.5, height),
            (radius - WALL * 1.5, 0.007),
            (0.0, 0.007),
        ]
    )
    # A D-shaped handle: half a torus in the xz plane on the +x side, overlapping the wall.
    major = height * 0.3
    minor = 0.006
    torus = trimesh.creation.torus(major_radius=major, minor_radius=minor, major_sections=32, minor_sections=12)
    torus.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    keep = trimesh.creation.box(extents=[major + minor + 0.01, 4 * minor, 2 * (major + minor) + 0.01])
    keep.apply_translation([(major + minor + 0.01) / 2, 0.0, 0.0])
    handle = trimesh.boolean.intersection([torus, keep], engine="manifold")
    handle.apply_translation([radius - minor, 0.0, height * 0.55])
    return trimesh.boolean.union([body, handle], engine="manifold")


# category -> (text label, generator)
PROCEDURAL: dict[str, tuple[str, Callable[[np.random.Generator], trimesh.Trimesh]]] = {
    "wine_glass": ("wine glass", wine_glass),
    "bottle": ("bottle", bottle),
    "beer_bottle": ("beer bottle", beer_bottle),
    "cup": ("cup", cup),
    "mug": ("mug", mug),
}


# --------------------------------------------------------------------------- the hard split's shapes
# Not solids of revolution: lofted superellipse sections (a box is a superellipse of high exponent, a
# flat bottle an ellipse), so the cross-section is not a disc and the front does not predict the back
# by rotation. Their category order is part of the library seed (append only).


def _superellipse(a: float, b: float, n: float, k: int) -> np.ndarray:
    """[k, 2] points of |x/a|^n + |y/b|^n = 1, counter-clockwise."""
    t = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
    c, s = np.cos(t), np.sin(t)
    return np.stack([a * np.sign(c) * np.abs(c) ** (2 / n), b * np.sign(s) * np.abs(s) ** (2 / n)], -1)


def _loft(sections: list[tuple[float, float, float, float]], k: int = 48) -> trimesh.Trimesh:
    """A watertight solid through horizontal superellipse sections (a, b, exponent, z), bottom to top, capped."""
    rings = [np.column_stack([_superellipse(a, b, n, k), np.full(k, z)]) for a, b, n, z in sections]
    vertices = np.concatenate([*rings, [[0.0, 0.0, sections[0][3]], [0.0, 0.0, sections[-1][3]]]])
    bottom, top = len(vertices) - 2, len(vertices) - 1
    faces = []
    for r in range(len(rings) - 1):
        for j in range(k):
            a, b = r * k + j, r * k + (j + 1) % k
            c, d = a + k, b + k
            faces += [[a, b, d], [a, d, c]]
    last = (len(rings) - 1) * k
    for j in range(k):
        faces.append([bottom, (j + 1) % k, j])
        faces.append([top, last + j, last + (j + 1) % k])
    mesh = trimesh.Trimesh(vertices, np.asarray(faces), process=True)
    mesh.fix_normals()
    return mesh


def box(rng: np.random.Generator) -> trimesh.Trimesh:
    """A pack (juice, tea, crackers): a rounded box at most 6.6 cm across its narrow side."""
    a = rng.uniform(0.022, 0.033)  # half of the narrow side (a hand's grasp)
    b = rng.uniform(0.030, 0.048)
    height = rng.uniform(0.07, 0.20)
    n = rng.uniform(6.0, 12.0)
    return _loft([(a, b, n, 0.0), (a, b, n, height)])


def flat_bottle(rng: np.random.Generator) -> trimesh.Trimesh:
    """A shampoo or detergent bottle: an elliptic body narrowing at the shoulder into a round neck."""
    a = rng.uniform(0.018, 0.028)
    b = a * rng.uniform(1.4, 2.0)
    body_h = rng.uniform(0.09, 0.17)
    shoulder = rng.uniform(0.02, 0.035)
    neck_r, neck_h = rng.uniform(0.009, 0.013), rng.uniform(0.015, 0.03)
    n = rng.uniform(2.0, 3.0)
    sections = [(a, b, n, 0.0), (a, b, n, body_h)]
    for t in np.linspace(0.25, 1.0, 4):
        s = np.sin(t * np.pi / 2)
        sections.append((a + (neck_r - a) * s, b + (neck_r - b) * s, n + (2.0 - n) * s, body_h + t * shoulder))
    sections.append((neck_r, neck_r, 2.0, body_h + shoulder + neck_h))
    return _loft(sections)


# category -> (text label, generator): the hard split only (never in the train and test pools)
PROCEDURAL_HARD: dict[str, tuple[str, Callable[[np.random.Generator], trimesh.Trimesh]]] = {
    "box": ("box", box),
    "flat_bottle": ("bottle", flat_bottle),
}
