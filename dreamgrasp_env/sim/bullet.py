"""One class that owns a PyBullet physics client, so nothing touches the global default client."""

from __future__ import annotations

import os
from dataclasses import dataclass
from enum import Enum
from typing import Any

import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

TIME_STEP = 1.0 / 240.0


def display_available() -> bool:
    """True when a GUI window could open (an X display is set)."""
    return bool(os.environ.get("DISPLAY"))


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


class BulletSim:
    """A private PyBullet client: DIRECT by default, GUI only when asked and a display exists.

    Every call goes through `self.client` (a `BulletClient` bound to this connection), so two
    simulations in one process, or in worker processes, never share state. The world's bodies
    are kept in a registry (name -> id and kind, as panda-gym's `PyBullet` keeps `_bodies_idx`),
    filled by whoever creates them and emptied by `reset`.
    """

    def __init__(self, gui: bool = False, time_step: float = TIME_STEP) -> None:
        mode = pybullet.GUI if (gui and display_available()) else pybullet.DIRECT
        self.client: Any = BulletClient(connection_mode=mode)
        self.gui = mode == pybullet.GUI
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
    def register(self, name: str, body_id: int, kind: BodyKind) -> int:
        """Record a created body under a unique readable name ("shelf/board", "object 2 (mug)")."""
        if name in self._bodies:
            raise ValueError(f"a body named {name!r} is registered already")
        entry = Body(name, int(body_id), kind)
        self._bodies[name] = entry
        self._by_id[entry.id] = entry
        return entry.id

    def body_id(self, name: str) -> int:
        return self._bodies[name].id

    def name_of(self, body_id: int) -> str:
        return self._by_id[body_id].name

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
