"""DreamGrasp reconstruction: posed RGB views + instance masks -> instance-wise Gaussians and meshes.

Depends on neither `dreamgrasp_env` nor `agents`. Entry point: `reconstruct(views, labels, workspace, config)`.
"""

from recon.config import ReconConfig, available_presets, load_preset
from recon.pipeline import ReconInstance, Reconstruction, reconstruct
from recon.views import ReconInputError, Views, Workspace

__all__ = [
    "ReconConfig",
    "ReconInputError",
    "ReconInstance",
    "Reconstruction",
    "Views",
    "Workspace",
    "available_presets",
    "load_preset",
    "reconstruct",
]
