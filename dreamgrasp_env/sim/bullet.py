"""One class that owns a PyBullet physics client, so nothing touches the global default client."""

from __future__ import annotations

import os
from typing import Any

import pybullet
import pybullet_data
from pybullet_utils.bullet_client import BulletClient

TIME_STEP = 1.0 / 240.0


def display_available() -> bool:
    """True when a GUI window could open (an X display is set)."""
    return bool(os.environ.get("DISPLAY"))


class BulletSim:
    """A private PyBullet client: DIRECT by default, GUI only when asked and a display exists.

    Every call goes through `self.client` (a `BulletClient` bound to this connection), so two
    simulations in one process, or in worker processes, never share state.
    """

    def __init__(self, gui: bool = False, time_step: float = TIME_STEP) -> None:
        mode = pybullet.GUI if (gui and display_available()) else pybullet.DIRECT
        self.client: Any = BulletClient(connection_mode=mode)
        self.gui = mode == pybullet.GUI
        self.time_step = time_step
        self.reset()

    def reset(self) -> None:
        """Empty the world and restore gravity, time step and the data path."""
        c = self.client
        c.resetSimulation()
        c.setAdditionalSearchPath(pybullet_data.getDataPath())
        c.setGravity(0.0, 0.0, -9.81)
        c.setTimeStep(self.time_step)
        c.setPhysicsEngineParameter(deterministicOverlappingPairs=1, numSolverIterations=100)
        if self.gui:
            c.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0)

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
