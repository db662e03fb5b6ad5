"""Collision shapes for object meshes: the hull when convex, else coacd pieces cached on disk by mesh hash."""

from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh


@dataclass(frozen=True)
class CoacdParams:
    """coacd settings tuned for speed on a 2-core CPU; part of the cache key."""

    threshold: float = 0.08
    max_convex_hull: int = 12
    resolution: int = 600
    mcts_iterations: int = 40
    mcts_depth: int = 2
    mcts_nodes: int = 12
    preprocess_resolution: int = 30
    seed: int = 0


def cache_dir() -> Path:
    """Where decompositions live: $DREAMGRASP_CACHE or ~/.cache/dreamgrasp."""
    root = Path(os.environ.get("DREAMGRASP_CACHE", Path.home() / ".cache" / "dreamgrasp"))
    path = root / "coacd"
    path.mkdir(parents=True, exist_ok=True)
    return path


def mesh_key(mesh: trimesh.Trimesh, params: CoacdParams) -> str:
    """Content hash of a mesh (vertices rounded to 0.1 mm) and the decomposition settings."""
    h = hashlib.sha256()
    h.update(np.round(np.asarray(mesh.vertices), 4).astype(np.float64).tobytes())
    h.update(np.asarray(mesh.faces, dtype=np.int64).tobytes())
    h.update(repr(sorted(asdict(params).items())).encode())
    return h.hexdigest()[:24]


def is_convex(mesh: trimesh.Trimesh, tol: float = 0.02) -> bool:
    """True when the mesh fills its convex hull to within `tol` of the hull's volume."""
    hull = mesh.convex_hull.volume
    return hull > 0 and mesh.is_volume and abs(hull - mesh.volume) <= tol * hull


def convex_pieces(mesh: trimesh.Trimesh, params: CoacdParams | None = None) -> tuple[list[np.ndarray], bool]:
    """Vertex arrays of convex pieces covering the mesh, and whether the cache was hit.

    Convex meshes return their hull. Others run coacd once; the result is stored as .npz keyed by
    the mesh hash, so later episodes (and other processes) load it in milliseconds.
    """
    if is_convex(mesh):
        return [np.asarray(mesh.convex_hull.vertices)], True
    params = params or CoacdParams()
    path = cache_dir() / f"{mesh_key(mesh, params)}.npz"
    if path.exists():
        try:
            data = np.load(path)
            return [data[k] for k in sorted(data.files, key=lambda s: int(s.split("_")[1]))], True
        except (OSError, ValueError, KeyError):
            path.unlink(missing_ok=True)  # a torn write from another process; recompute
    import coacd

    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)),
        threshold=params.threshold,
        max_convex_hull=params.max_convex_hull,
        preprocess_mode="auto" if mesh.is_volume else "on",
        preprocess_resolution=params.preprocess_resolution,
        resolution=params.resolution,
        mcts_iterations=params.mcts_iterations,
        mcts_max_depth=params.mcts_depth,
        mcts_nodes=params.mcts_nodes,
        seed=params.seed,
    )
    pieces = [np.asarray(v, dtype=np.float64) for v, _ in parts]
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, **{f"part_{i}": v for i, v in enumerate(pieces)})
    os.replace(tmp, path)
    return pieces, False


def pieces_obj_file(pieces: list[np.ndarray]) -> Path:
    """An OBJ with one object per convex piece; PyBullet loads it as a compound of convex hulls.

    Written once per content hash into the cache folder (PyBullet takes hulls only from files).
    """
    h = hashlib.sha256()
    for p in pieces:
        h.update(np.round(p, 6).tobytes())
    path = cache_dir() / f"pieces_{h.hexdigest()[:24]}.obj"
    if not path.exists():
        lines, base = [], 1
        for i, p in enumerate(pieces):
            hull = trimesh.convex.convex_hull(p)
            lines.append(f"o piece_{i}")
            lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in hull.vertices]
            lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in hull.faces]
            base += len(hull.vertices)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text("\n".join(lines) + "\n")
        os.replace(tmp, path)
    return path
