"""Collision shapes for object meshes: the hull when convex, else coacd pieces cached on disk by mesh hash.

The cache also holds the OBJ files PyBullet loads (the pieces as a compound of hulls, and visual
meshes). Every cached file is checked when read: an .npz must hold part_0..part_{N-1}, each a finite
[n, 3] float array with n >= 4 (and match the SHA-256 kept in its zip comment when it has one); an
.obj must carry its header (key, counts, SHA-256 of the body) and end line. A file that fails is
logged as a warning naming it and rebuilt; every write goes to a temporary file in the same folder
and is renamed over the old one, so readers in other processes see the old file or the new, never
a torn one.
"""

from __future__ import annotations

import hashlib
import io
import logging
import os
import re
import tempfile
import threading
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import trimesh

log = logging.getLogger(__name__)
_announced: set[str] = set()  # the first-use builds this process has said it is doing


def announce_once(kind: str, message: str, *args) -> None:
    """Log a first-use build (what is happening, how long it takes, where it is cached) once per process."""
    if kind not in _announced:
        _announced.add(kind)
        log.info(message, *args)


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


class CacheFileInvalid(ValueError):
    """A cached file that cannot be used as it is (the message says why); it is rebuilt."""


def _write_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file in the same folder and an atomic rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------- coacd pieces (.npz)
_NPZ_TAG = b"dreamgrasp-pieces-sha256:"


def _pieces_digest(key: str, pieces: list[np.ndarray]) -> str:
    h = hashlib.sha256(key.encode())
    for p in pieces:
        a = np.ascontiguousarray(p, dtype="<f8")
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _pieces_npz(key: str, pieces: list[np.ndarray]) -> bytes:
    """The .npz bytes: part_0..part_{N-1} and, in the zip comment, a SHA-256 of key and pieces."""
    buf = io.BytesIO()
    np.savez(buf, **{f"part_{i}": np.asarray(v, dtype=np.float64) for i, v in enumerate(pieces)})
    with zipfile.ZipFile(buf, "a") as zf:  # numpy ignores the comment; older readers load the file as before
        zf.comment = _NPZ_TAG + _pieces_digest(key, pieces).encode()
    return buf.getvalue()


def _check_pieces(pieces: list[np.ndarray]) -> None:
    for i, p in enumerate(pieces):
        if p.dtype.kind != "f" or p.ndim != 2 or p.shape[1] != 3 or p.shape[0] < 4:
            raise CacheFileInvalid(f"part_{i} is {p.dtype} {p.shape}, not a float [n>=4, 3] array")
        if not np.isfinite(p).all():
            raise CacheFileInvalid(f"part_{i} has non-finite values")


def read_pieces(path: Path, key: str) -> list[np.ndarray]:
    """The pieces stored at `path` for cache key `key`; raises CacheFileInvalid saying what is wrong."""
    try:
        with zipfile.ZipFile(path) as zf:
            comment = zf.comment
        with np.load(path, allow_pickle=False) as data:
            names = set(data.files)
            expected = {f"part_{i}" for i in range(len(names))}
            if not names or names != expected:
                raise CacheFileInvalid(f"arrays {sorted(names)}, expected part_0..part_{len(names) - 1}")
            pieces = [np.asarray(data[f"part_{i}"]) for i in range(len(names))]
    except CacheFileInvalid:
        raise
    except Exception as error:  # BadZipFile, EOFError, zlib.error, ValueError, ...: all mean unreadable
        raise CacheFileInvalid(f"unreadable ({type(error).__name__}: {error})") from error
    _check_pieces(pieces)
    if comment.startswith(_NPZ_TAG) and comment[len(_NPZ_TAG) :].decode(errors="replace") != _pieces_digest(
        key, pieces
    ):
        raise CacheFileInvalid("content does not match its SHA-256")
    return [p.astype(np.float64, copy=False) for p in pieces]


def convex_pieces(mesh: trimesh.Trimesh, params: CoacdParams | None = None) -> tuple[list[np.ndarray], bool]:
    """Vertex arrays of convex pieces covering the mesh, and whether the cache was hit.

    Convex meshes return their hull. Others run coacd once; the result is stored as .npz keyed by
    the mesh hash, so later episodes (and other processes) load it in milliseconds. A cached file
    that does not load or fails its checks is logged and recomputed (coacd is seeded: the same pieces).
    """
    if is_convex(mesh):
        return [np.asarray(mesh.convex_hull.vertices)], True
    params = params or CoacdParams()
    key = mesh_key(mesh, params)
    path = cache_dir() / f"{key}.npz"
    if path.exists():
        try:
            return read_pieces(path, key), True
        except CacheFileInvalid as error:
            log.warning("coacd cache file %s is invalid (%s); recomputing it", path, error)
    announce_once(
        "coacd",
        "building convex collision pieces with coacd (once per object, 1-10 s each; cached in %s; "
        "python -m agents.warm builds them all)",
        cache_dir(),
    )
    pieces = _run_coacd(mesh, params)
    _write_atomic(path, _pieces_npz(key, pieces))
    return pieces, False


def _run_coacd(mesh: trimesh.Trimesh, params: CoacdParams) -> list[np.ndarray]:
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
    return [np.asarray(v, dtype=np.float64) for v, _ in parts]


# ---------------------------------------------------------------- OBJ files for PyBullet
_OBJ_HEADER = re.compile(
    rb"# dreamgrasp (?P<kind>\w+) v1 key=(?P<key>\w+) objects=(?P<o>\d+) vertices=(?P<v>\d+) "
    rb"faces=(?P<f>\d+) sha256=(?P<sha>[0-9a-f]{64})\n"
)
_OBJ_END = b"# end\n"
_VALID: dict[Path, tuple[int, int, int]] = {}  # path -> (inode, size, mtime) when last found valid
_VALID_LOCK = threading.Lock()


def _obj_bytes(kind: str, key: str, body: list[str]) -> bytes:
    text = "\n".join(body).encode() + b"\n"
    counts = {t: sum(line.startswith(f"{t} ") for line in body) for t in ("o", "v", "f")}
    header = (
        f"# dreamgrasp {kind} v1 key={key} objects={counts['o']} vertices={counts['v']} faces={counts['f']} "
        f"sha256={hashlib.sha256(text).hexdigest()}\n"
    )
    return header.encode() + text + _OBJ_END


def check_obj(path: Path, kind: str, key: str) -> None:
    """Raise CacheFileInvalid unless `path` is a complete cached OBJ of this kind and key."""
    try:
        data = path.read_bytes()
    except OSError as error:
        raise CacheFileInvalid(f"unreadable ({error})") from error
    first, _, rest = data.partition(b"\n")
    m = _OBJ_HEADER.fullmatch(first + b"\n")
    if m is None:
        raise CacheFileInvalid("no dreamgrasp header line" if data else "empty file")
    if (m["kind"].decode(), m["key"].decode()) != (kind, key):
        raise CacheFileInvalid(f"header names {m['kind'].decode()} {m['key'].decode()}, expected {kind} {key}")
    if not rest.endswith(_OBJ_END):
        raise CacheFileInvalid("no end line (truncated)")
    body = rest[: -len(_OBJ_END)]
    if hashlib.sha256(body).hexdigest() != m["sha"].decode():
        raise CacheFileInvalid("body does not match its SHA-256")
    lines = body.split(b"\n")
    for tag, want in ((b"o", m["o"]), (b"v", m["v"]), (b"f", m["f"])):
        got = sum(line.startswith(tag + b" ") for line in lines)
        if got != int(want):
            raise CacheFileInvalid(f"{got} {tag.decode()} lines, header says {int(want)}")


def _read_or_none(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except OSError:
        return None


def _cached_obj(kind: str, key: str, make_body: Callable[[], list[str]]) -> Path:
    """`<cache>/<kind>_<key>.obj`, checked once per process (again whenever the file changes), rebuilt when invalid."""
    path = cache_dir() / f"{kind}_{key}.obj"
    try:
        st = path.stat()
        stamp = (st.st_ino, st.st_size, st.st_mtime_ns)
    except FileNotFoundError:
        stamp = None
    if stamp is not None and _VALID.get(path) == stamp:
        return path
    problem = None
    if stamp is not None:
        try:
            check_obj(path, kind, key)
            with _VALID_LOCK:
                _VALID[path] = stamp
            return path
        except CacheFileInvalid as error:
            problem = error
    data = _obj_bytes(kind, key, make_body())
    if problem is not None:
        if _read_or_none(path) == data.partition(b"\n")[2].removesuffix(_OBJ_END):
            log.info("cache file %s has no header (written by an older version); adding it", path)
        else:
            log.warning("cache file %s is invalid (%s); rebuilding it", path, problem)
    _write_atomic(path, data)
    st = path.stat()
    with _VALID_LOCK:
        _VALID[path] = (st.st_ino, st.st_size, st.st_mtime_ns)
    return path


def pieces_obj_file(pieces: list[np.ndarray]) -> Path:
    """An OBJ with one object per convex piece; PyBullet loads it as a compound of convex hulls.

    Written once per content hash into the cache folder (PyBullet takes hulls only from files).
    """
    h = hashlib.sha256()
    for p in pieces:
        h.update(np.round(p, 6).tobytes())

    def body() -> list[str]:
        lines, base = [], 1
        for i, p in enumerate(pieces):
            hull = trimesh.convex.convex_hull(p)
            lines.append(f"o piece_{i}")
            lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in hull.vertices]
            lines += [f"f {a + base} {b + base} {c + base}" for a, b, c in hull.faces]
            base += len(hull.vertices)
        return lines

    return _cached_obj("pieces", h.hexdigest()[:24], body)


def visual_obj_file(mesh: trimesh.Trimesh) -> Path:
    """An OBJ of the mesh with its vertex normals, for `createVisualShape(fileName=...)`.

    PyBullet keeps the data of visual shapes made from vertex lists past `resetSimulation` (about
    0.4 MB per reset of a 2-object scene); shapes loaded from files do not grow. Vertices and normals
    are written exactly (repr), so the pictures are bit-identical to those of the vertex lists.
    """
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    normals = np.ascontiguousarray(mesh.vertex_normals, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    h = hashlib.sha256()
    for a in (vertices, normals, faces):
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())

    def body() -> list[str]:
        lines = ["o mesh"]
        lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
        lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in normals.tolist()]
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in (faces + 1).tolist()]
        return lines

    return _cached_obj("visual", h.hexdigest()[:24], body)


def textured_obj_file(mesh: trimesh.Trimesh, rest: np.ndarray | None = None) -> Path:
    """An OBJ of the mesh with vertex normals and texture coordinates, for a texture on the body.

    The coordinates wrap the object as a label does: u the angle about its own vertical axis (the
    library frame, undoing `rest` [3,3] for a laid-down asset), v the height. They are written per face
    corner, so a face across the seam takes u past 1 (textures repeat) instead of smearing the whole
    texture over one column of faces.
    """
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    normals = np.ascontiguousarray(mesh.vertex_normals, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    local = vertices @ (np.eye(3) if rest is None else np.asarray(rest, dtype=float))  # R^T v, as rows
    u = (np.arctan2(local[:, 1], local[:, 0]) / (2 * np.pi)) % 1.0
    v = (local[:, 2] - local[:, 2].min()) / max(float(np.ptp(local[:, 2])), 1e-9)
    fu, fv = u[faces], v[faces]
    on_axis = (np.hypot(local[:, 0], local[:, 1]) < 1e-6)[faces]  # no angle there: take the face's others'
    seam = np.where(on_axis, np.nan, fu)
    seam = np.nanmax(seam, 1, initial=0.0) - np.nanmin(np.where(on_axis, 2.0, fu), 1) > 0.5
    fu[seam] = np.where(fu[seam] < 0.5, fu[seam] + 1.0, fu[seam])
    if on_axis.any():
        others = np.where(on_axis, np.nan, fu)
        fill = np.nanmean(np.where(on_axis.all(1, keepdims=True), 0.0, others), 1, keepdims=True)
        fu = np.where(on_axis, np.broadcast_to(fill, fu.shape), fu)
    uv = np.stack([fu.ravel(), fv.ravel()], -1)
    h = hashlib.sha256()
    for a in (vertices, normals, faces, uv):
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())

    def body() -> list[str]:
        lines = ["o mesh"]
        lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
        lines += [f"vt {a!r} {b!r}" for a, b in uv.tolist()]
        lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in normals.tolist()]
        corners = np.arange(1, 3 * len(faces) + 1).reshape(-1, 3).tolist()
        lines += [
            f"f {a}/{ta}/{a} {b}/{tb}/{b} {c}/{tc}/{c}"
            for (a, b, c), (ta, tb, tc) in zip((faces + 1).tolist(), corners, strict=True)
        ]
        return lines

    return _cached_obj("textured", h.hexdigest()[:24], body)
