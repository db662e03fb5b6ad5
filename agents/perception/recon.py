"""Reconstruction-based perception: two RGB views -> `recon.reconstruct` -> one mesh and hull per instance."""

from __future__ import annotations

from agents.perception.scene import InstanceEstimate, SceneEstimate
from agents.perception.views import recon_input


class ReconPerception:
    """The DreamGrasp interface: the observation's masks and the env's labels are recon's input (as the
    paper does in simulation); the shelf's inner space is the workspace. Instances recon could not
    separate or lost are listed in `SceneEstimate.lost_ids`, never silently dropped. The last
    reconstruction is kept in `last` (timings, backend, Gaussians) for logs and pictures.
    """

    def __init__(self, preset: str = "cgc", overrides: dict | None = None, progress: bool = False) -> None:
        from recon import load_preset

        self.config = load_preset(preset, overrides)  # fails now, with the list of presets, if unknown
        self.name = f"recon:{self.config.name}"
        self.progress = progress
        self.last = None

    def perceive(self, obs: dict, info: dict) -> SceneEstimate:
        from recon import reconstruct

        given = recon_input(obs, info)
        result = reconstruct(given.views, given.labels, given.workspace, self.config, progress=self.progress)
        self.last = result
        instances, lost = {}, []
        for inst in result.instances:
            if inst.lost or inst.id not in given.labels:
                lost.append(inst.id)
                continue
            instances[inst.id] = InstanceEstimate(inst.id, inst.label, inst.mesh, inst.hull)
        lost += [i for i in given.labels if i not in instances and i not in lost]
        return SceneEstimate(instances, source=self.name, lost_ids=sorted(lost))
