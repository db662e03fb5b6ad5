"""One class that owns a PyBullet physics client, so nothing touches the global default client."""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import ctypes.util
import hashlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

TIME_STEP = 1.0 / 240.0


class GuiUnavailable(RuntimeError):
    """A PyBullet GUI was asked for but cannot open; the message says why and what to do instead."""


def display_available() -> bool:
    """True when a GUI window could open (an X display is set)."""
    return bool(os.environ.get("DISPLAY"))


_XOPEN_PROBE = """
import ctypes, sys
x11 = ctypes.CDLL(sys.argv[1])
x11.XOpenDisplay.restype = ctypes.c_void_p
x11.XOpenDisplay.argtypes = [ctypes.c_char_p]
sys.exit(0 if x11.XOpenDisplay(sys.argv[2].encode()) else 3)
"""


def x_display_problem(display: str, timeout: float = 5.0) -> str | None:
    """Why no X client could open `display` (":0", "host:1.0", "unix:2"), or None when one can.

    PyBullet's GUI calls exit() from C when XOpenDisplay fails, taking the interpreter with it, so
    the display is tried here first: a connection to the server's socket (/tmp/.X11-unix/X<n>,
    Linux's abstract socket of that name, or TCP port 6000 + n), then, when libX11 is installed,
    XOpenDisplay itself in a child process (it has no time-out of its own, and it also finds a
    server that refuses this client, e.g. for want of an Xauthority cookie).
    """
    host, _, rest = display.rpartition(":")
    number = rest.split(".")[0]
    if not number.isdigit():
        return f"DISPLAY={display!r} is not of the form [host]:number[.screen]"
    if not _x_socket_answers(host, int(number), min(timeout, 2.0)):
        return f"no X server listens at DISPLAY={display!r}"
    lib = ctypes.util.find_library("X11")
    if lib is None:
        return None  # a server listens; nothing more can be checked without libX11
    try:
        probe = subprocess.run([sys.executable, "-c", _XOPEN_PROBE, lib, display], capture_output=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return f"the X server at DISPLAY={display!r} did not answer within {timeout:g} s"
    if probe.returncode != 0:
        return f"the X server at DISPLAY={display!r} refused a connection (is this user authorised? see xauth)"
    return None


def _x_socket_answers(host: str, number: int, timeout: float) -> bool:
    if host in ("", "unix"):  # local: the server's socket file, or Linux's abstract socket of that name
        for path in (f"/tmp/.X11-unix/X{number}", f"\0/tmp/.X11-unix/X{number}"):
            with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
                sock.settimeout(timeout)
                try:
                    sock.connect(path)
                    return True
                except OSError:
                    pass
        if host == "unix":
            return False
        host = "localhost"  # libX11 tries TCP on localhost too
    try:
        with socket.create_connection((host, 6000 + number), timeout=timeout):
            return True
    except OSError:
        return False


_STDOUT_LOCK = threading.Lock()


@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Send file descriptor 1 to /dev/null for the block, then restore it.

    PyBullet's C code prints (`argv[0]=` on every connect, thread start-up lines in GUI mode) to
    the process's stdout, where it would corrupt output meant for parsing (`dreamgrasp rollout`'s
    JSON). Python's buffers are flushed before the switch and C's stdio buffers before the switch
    back, so nothing written by either side before the block is lost or lands inside it.
    """
    with _STDOUT_LOCK:
        for stream in (sys.stdout, sys.__stdout__):
            try:
                if stream is not None:
                    stream.flush()
            except (OSError, ValueError):
                pass
        try:
            saved = os.dup(1)
        except OSError:  # no fd 1 to protect
            yield
            return
        _c_fflush()
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            try:
                os.dup2(devnull, 1)
            finally:
                os.close(devnull)
            yield
        finally:
            _c_fflush()  # what C buffered inside the block goes to /dev/null, not after it
            os.dup2(saved, 1)
            os.close(saved)


def _c_fflush() -> None:
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # no C library handle (Windows): nothing buffered to worry about
        pass


_MESH_DIR: str | None = None
_MESH_DIR_LOCK = threading.Lock()


def _mesh_dir() -> str:
    """A private folder for the short-lived OBJ files of `Client.createVisualShape` (removed at exit)."""
    global _MESH_DIR
    with _MESH_DIR_LOCK:
        if _MESH_DIR is None or not os.path.isdir(_MESH_DIR):
            _MESH_DIR = tempfile.mkdtemp(prefix="dreamgrasp-meshes-")
            atexit.register(shutil.rmtree, _MESH_DIR, True)
        return _MESH_DIR


class Client(BulletClient):
    """A `BulletClient` whose mesh visual shapes given as vertex lists are loaded from an OBJ file.

    PyBullet keeps the memory of every `createVisualShape(GEOM_MESH, vertices=...)` for the life of
    the process, even past `resetSimulation` and `disconnect` (about 0.2 MB per call for a
    640-vertex mesh), so a process that builds worlds or renders meshes over and over grows
    without bound; the same mesh loaded from a file does not. The file is written just before the
    call (vertices and normals exactly, by repr) and removed after it: PyBullet reads it at once.
    Calls with texture coordinates, a file name already, or another shape type pass straight on.
    """

    def __del__(self) -> None:
        # A signal (Ctrl-C) can cut __init__ short before `_client` is set; BulletClient.__del__ would then look
        # it up through __getattr__ on the pybullet module and print "AttributeError: ... '_client'" at exit.
        if "_client" in self.__dict__:
            super().__del__()

    def createVisualShape(self, shapeType, *args, **kw):  # noqa: N802 - PyBullet's name
        if args or shapeType != pybullet.GEOM_MESH or "vertices" not in kw or "fileName" in kw or "uvs" in kw:
            return pybullet.createVisualShape(shapeType, *args, physicsClientId=self._client, **kw)
        vertices = np.asarray(kw.pop("vertices"), dtype=np.float64).reshape(-1, 3)
        indices = np.asarray(kw.pop("indices"), dtype=np.int64).reshape(-1, 3) if "indices" in kw else None
        normals = kw.pop("normals", None)
        normals = None if normals is None else np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        if indices is None:  # PyBullet's reading of vertices alone: consecutive triples
            indices = np.arange(len(vertices) - len(vertices) % 3).reshape(-1, 3)
        lines = ["o mesh"]
        lines += [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
        if normals is not None and len(normals) == len(vertices):
            lines += [f"vn {x!r} {y!r} {z!r}" for x, y, z in normals.tolist()]
            lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in (indices + 1).tolist()]
        else:
            lines += [f"f {a} {b} {c}" for a, b, c in (indices + 1).tolist()]
        text = "\n".join(lines) + "\n"
        # Named by content (and writer), so a name never stands for two different meshes.
        digest = hashlib.sha256(text.encode()).hexdigest()[:24]
        path = os.path.join(_mesh_dir(), f"{digest}-{os.getpid()}-{threading.get_ident()}.obj")
        with open(path, "w") as f:
            f.write(text)
        try:
            return pybullet.createVisualShape(shapeType, *args, fileName=path, physicsClientId=self._client, **kw)
        finally:
            os.unlink(path)


def connect(gui: bool) -> tuple[Any, bool]:
    """A new `Client` (GUI when asked for and a display is set, else DIRECT) and whether it is a GUI.

    Raises `GuiUnavailable` instead of letting PyBullet end the process when DISPLAY names no
    reachable X server, and a RuntimeError when PyBullet refuses the connection.
    """
    display = os.environ.get("DISPLAY", "")
    use_gui = gui and display_available()
    problem = x_display_problem(display) if use_gui else None
    if problem:
        raise GuiUnavailable(
            f"render_mode='human' opens a PyBullet window, but {problem}; "
            "start an X server (e.g. Xvfb), fix DISPLAY, or use render_mode='rgb_array'"
        )
    mode = pybullet.GUI if use_gui else pybullet.DIRECT
    with quiet_c_stdout():
        client = Client(connection_mode=mode)
    if getattr(client, "_client", -1) < 0:
        what = "a GUI (only one per process)" if use_gui else "a DIRECT"
        raise RuntimeError(f"PyBullet refused {what} connection")
    return client, use_gui


class BodyKind(Enum):
    """What a body in the world is; the executor's contact rules are written in these kinds."""

    ROBOT = "robot"
    SHELF = "shelf"  # the compartment's boards and walls
    FIXTURE = "fixture"  # other static furniture the robot must not touch (the side table)
    GROUND = "ground"  # the floor plane: outside contact monitoring
    OBJECT = "object"  # the scene's movable objects


@dataclass(frozen=True)
class Body:
    name: str
    id: int
    kind: BodyKind
    instance_id: int | None = None  # objects: the scene's instance id (the masks' id)
    label: str | None = None  # objects: the text label


class BulletSim:
    """A private PyBullet client: DIRECT by default, GUI only when asked and a display exists.

    Every call goes through `self.client` (a `BulletClient` bound to this connection), so two
    simulations in one process, or in worker processes, never share state. The world's bodies
    are kept in a registry (name -> id and kind, as panda-gym's `PyBullet` keeps `_bodies_idx`),
    filled by whoever creates them and emptied by `reset`.
    """

    def __init__(self, gui: bool = False, time_step: float = TIME_STEP) -> None:
        self.client: Any = None
        self.client, self.gui = connect(gui)
        self.time_step = time_step
        self.reset()

    def reset(self) -> None:
        """Empty the world (and the registry) and restore gravity, time step and the data path."""
        self._bodies: dict[str, Body] = {}
        self._by_id: dict[int, Body] = {}
        c = self.client
        c.resetSimulation()
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(self.time_step)
        c.setPhysicsEngineParameter(deterministicOverlappingPairs=1, numSolverIterations=100)
        if self.gui:
            c.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0)

    # ---------------------------------------------------------------- body registry
    def register(
        self, name: str, body_id: int, kind: BodyKind, instance_id: int | None = None, label: str | None = None
    ) -> int:
        """Record a created body under a unique readable name ("shelf/board", "object 2 (mug)"); objects also
        under their instance id and label, so that outcomes can name them as data."""
        if name in self._bodies:
            raise ValueError(f"a body named {name!r} is registered already")
        entry = Body(name, int(body_id), kind, instance_id, label)
        self._bodies[name] = entry
        self._by_id[entry.id] = entry
        return entry.id

    def body_id(self, name: str) -> int:
        return self._bodies[name].id

    def name_of(self, body_id: int) -> str:
        return self._by_id[body_id].name

    def body(self, body_id: int) -> Body:
        """The registry entry of a body id."""
        return self._by_id[body_id]

    def kind_of(self, body_id: int) -> BodyKind | None:
        """The kind of a registered body; None for a body nobody registered."""
        entry = self._by_id.get(body_id)
        return None if entry is None else entry.kind

    def ids(self, *kinds: BodyKind) -> set[int]:
        """Ids of the registered bodies of the given kinds."""
        return {b.id for b in self._bodies.values() if b.kind in kinds}

    @property
    def bodies(self) -> dict[str, Body]:
        """name -> Body, in creation order (a copy)."""
        return dict(self._bodies)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.client.stepSimulation()

    @property
    def connected(self) -> bool:
        return self.client is not None and self.client.isConnected()

    def close(self) -> None:
        """Disconnect; safe to call twice."""
        if self.client is not None:
            try:
                if self.client.isConnected():
                    self.client.disconnect()
            finally:
                self.client = None

    def __del__(self) -> None:  # pragma: no cover - interpreter shutdown order varies
        try:
            self.close()
        except Exception:
            pass
