"""Perception: observation -> SceneEstimate (instances with world-frame meshes and convex hulls).

`OraclePerception` reads the simulator's ground truth; `ReconPerception` reconstructs from the two
views; both follow the `Perception` protocol. `recon_input` is the one observation-to-recon adapter.
"""

from agents.perception.oracle import OraclePerception
from agents.perception.recon import ReconPerception
from agents.perception.scene import InstanceEstimate, LostInstance, Perception, SceneEstimate
from agents.perception.views import ReconInput, recon_input

__all__ = [
    "InstanceEstimate",
    "LostInstance",
    "OraclePerception",
    "Perception",
    "ReconInput",
    "ReconPerception",
    "SceneEstimate",
    "recon_input",
]
