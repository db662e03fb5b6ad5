"""The on-disk cache heals: every kind of cached file, broken in turn, is detected, logged and rebuilt,
and the same seed then stands the same scene as with a clean cache."""

from __future__ import annotations

import io
import logging
import os
import zipfile
from collections.abc import Callable
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import dreamgrasp_env  # noqa: F401
from dreamgrasp_env.objects import collision
from dreamgrasp_env.objects.library import ObjectLibrary

NAMES = ["cup/00", "random/005"]  # small meshes: coacd takes about a second each
SEED = 3


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    """A cache built from nothing, the files of NAMES[0] in it, and the poses of the clean scene."""
    root = tmp_path_factory.mktemp("cache")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DREAMGRASP_CACHE", str(root))
        poses = scene_poses()
        lib = ObjectLibrary()
        asset = lib.asset(NAMES[0])
        files = {
            "npz": collision.cache_dir() / f"{collision.mesh_key(asset.mesh, lib.coacd_params)}.npz",
            "pieces": collision.pieces_obj_file(asset.collision_pieces),
            "visual": collision.visual_obj_file(asset.mesh),
        }
    assert all(p.is_file() for p in files.values())
    return root, files, poses


def scene_poses() -> dict[int, np.ndarray]:
    """Object poses after a seeded reset, with a fresh library so the cache on disk is really read."""
    env = gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=2, image_size=32, library=ObjectLibrary())
    try:
        env.reset(seed=SEED, options={"objects": NAMES})
        gt = env.unwrapped.ground_truth()
        return {i: gt.instances[i].pose for i in sorted(gt.instances)}
    finally:
        env.close()


def _cut(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _garbage(path: Path) -> None:
    path.write_bytes(np.random.default_rng(0).bytes(path.stat().st_size))


def _flip(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _empty(path: Path) -> None:
    path.write_bytes(b"")


def _savez(path: Path, comment: bytes = b"", **arrays) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    if comment:
        with zipfile.ZipFile(buf, "a") as zf:
            zf.comment = comment
    path.write_bytes(buf.getvalue())


def _wrong_shape(path: Path) -> None:
    _savez(path, part_0=np.zeros((6, 2)), part_1=np.zeros((6, 3)))


def _missing_array(path: Path) -> None:
    _savez(path, part_1=np.ones((6, 3)))


def _stray_array(path: Path) -> None:
    _savez(path, part_0=np.ones((6, 3)), weights=np.ones(3))


def _nan(path: Path) -> None:
    with np.load(path) as data:
        arrays = {k: data[k].copy() for k in data.files}
    arrays["part_0"][0, 0] = np.nan
    _savez(path, **arrays)


def _other_content(path: Path) -> None:
    """Valid arrays, but not the ones its checksum was written for."""
    with zipfile.ZipFile(path) as zf:
        comment = zf.comment
    with np.load(path) as data:
        arrays = {k: data[k] + 0.01 for k in data.files}
    _savez(path, comment=comment, **arrays)


def _edit_vertex(path: Path) -> None:
    lines = path.read_text().splitlines(keepends=True)
    i = next(i for i, line in enumerate(lines) if line.startswith("v "))
    lines[i] = "v 0.5 0.5 0.5\n"
    path.write_text("".join(lines))


def _no_end(path: Path) -> None:
    path.write_text(path.read_text().removesuffix("# end\n"))


CASES: list[tuple[str, Callable[[Path], None]]] = [
    ("npz", _cut),
    ("npz", _garbage),
    ("npz", _flip),
    ("npz", _empty),
    ("npz", _wrong_shape),
    ("npz", _missing_array),
    ("npz", _stray_array),
    ("npz", _nan),
    ("npz", _other_content),
    ("pieces", _cut),
    ("pieces", _empty),
    ("pieces", _garbage),
    ("pieces", _edit_vertex),
    ("pieces", _no_end),
    ("visual", _cut),
    ("visual", _empty),
    ("visual", _edit_vertex),
]


def _check(kind: str, path: Path) -> None:
    if kind == "npz":
        key = path.stem
        collision.read_pieces(path, key)
    else:
        collision.check_obj(path, kind, path.stem.split("_", 1)[1])


@pytest.mark.parametrize(("kind", "corrupt"), CASES, ids=[f"{k}-{f.__name__[1:]}" for k, f in CASES])
def test_a_broken_cache_file_is_rebuilt_and_the_scene_is_the_same(clean, monkeypatch, caplog, kind, corrupt):
    root, files, poses = clean
    monkeypatch.setenv("DREAMGRASP_CACHE", str(root))
    path = files[kind]
    good = path.read_bytes()
    corrupt(path)
    with pytest.raises(collision.CacheFileInvalid):
        _check(kind, path)
    with caplog.at_level(logging.WARNING, logger=collision.__name__):
        again = scene_poses()
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert any(str(path) in w for w in warnings), warnings
    _check(kind, path)  # valid again
    assert path.read_bytes() == good  # rebuilt as it was (coacd is seeded)
    assert list(again) == list(poses)
    for i in poses:
        np.testing.assert_array_equal(again[i], poses[i])
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]  # no temporary files left


def test_old_files_without_checksums_still_load(tmp_path, monkeypatch, caplog):
    """Files written before the checks (no zip comment, no OBJ header) are used, not recomputed."""
    monkeypatch.setenv("DREAMGRASP_CACHE", str(tmp_path))
    mesh = ObjectLibrary().mesh(NAMES[0])
    pieces, hit = collision.convex_pieces(mesh)
    assert not hit
    npz = collision.cache_dir() / f"{collision.mesh_key(mesh, collision.CoacdParams())}.npz"
    _savez(npz, **{f"part_{i}": p for i, p in enumerate(pieces)})  # as the old writer did
    obj = collision.pieces_obj_file(pieces)
    text = obj.read_text()
    obj.write_text(text.split("\n", 1)[1].removesuffix("# end\n"))  # the old writer's file
    with caplog.at_level(logging.INFO, logger=collision.__name__):
        again, hit = collision.convex_pieces(mesh)
        assert collision.pieces_obj_file(again) == obj
    assert hit and all(np.array_equal(a, b) for a, b in zip(again, pieces, strict=True))
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert obj.read_text() == text  # given its header, same geometry


def test_a_file_broken_after_it_was_checked_is_checked_again(tmp_path, monkeypatch):
    monkeypatch.setenv("DREAMGRASP_CACHE", str(tmp_path))
    mesh = ObjectLibrary().mesh(NAMES[1])
    path = collision.visual_obj_file(mesh)
    good = path.read_bytes()
    _cut(path)
    os.utime(path, ns=(1, 1))  # a new stamp even on a coarse clock
    assert collision.visual_obj_file(mesh) == path and path.read_bytes() == good


def test_vertex_list_visual_shapes_go_through_a_file_and_render_the_same():
    """`Client.createVisualShape(vertices=...)` (PyBullet keeps the memory of those calls for good)
    loads the mesh from a short-lived OBJ: the same pixels with normals, the same depth and ids
    without, and no file left behind."""
    import pybullet

    from dreamgrasp_env.sim import bullet
    from dreamgrasp_env.sim.camera import CameraConfig, render

    mesh = ObjectLibrary().mesh(NAMES[0])
    cam = CameraConfig("a", 48, 48, eye=(0.3, 0.1, 0.2))
    for normals in (True, False):
        kw = {
            "vertices": mesh.vertices.tolist(),
            "indices": mesh.faces.reshape(-1).tolist(),
            "rgbaColor": (0.8, 0.3, 0.2, 1),
        }
        if normals:
            kw["normals"] = mesh.vertex_normals.tolist()
        images = []
        for direct in (True, False):
            sim = bullet.BulletSim()
            c = sim.client
            assert isinstance(c, bullet.Client)
            if direct:  # PyBullet's own vertex-list path
                vis = pybullet.createVisualShape(pybullet.GEOM_MESH, physicsClientId=c._client, **kw)
            else:
                vis = c.createVisualShape(c.GEOM_MESH, **kw)
            c.createMultiBody(0.0, -1, vis)
            images.append(render(c, cam))
            sim.close()
        a, b = images
        assert (a.body_ids >= 0).sum() > 50
        np.testing.assert_array_equal(a.depth, b.depth)
        np.testing.assert_array_equal(a.body_ids, b.body_ids)
        if normals:
            np.testing.assert_array_equal(a.rgb, b.rgb)
    assert not os.listdir(bullet._mesh_dir())


def test_a_first_use_build_says_so_once(caplog) -> None:
    import logging

    from dreamgrasp_env.objects import collision

    collision._announced.discard("test-build")
    with caplog.at_level(logging.INFO, logger=collision.log.name):
        for _ in range(3):
            collision.announce_once("test-build", "building %s (once)", "something")
    assert [r.getMessage() for r in caplog.records] == ["building something (once)"]
