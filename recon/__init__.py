"""DreamGrasp reconstruction: posed RGB views + instance masks -> instance-wise Gaussians and meshes.

Depends on neither `dreamgrasp_env` nor `agents`. Entry point: `reconstruct(views, labels, workspace, config)`.

Layers, bottom up: inputs (`views`, `io`, `synthetic`), the model (`gaussians`), rendering (`rasterize/`,
`render`, `cameras`), training (`losses`, `strategy` for densification, `training` for the step both
stages share), the priors (`priors/`: the `Guidance` interface in `priors.base`, `guidance.make_guidance`
picks one), the stages (`stages/`: coarse, segment, refine), export (`tsdf`), `pipeline` (`reconstruct`),
and `figures`, `metrics`. Presets are YAML files inside the package (`recon/presets/`).
"""

from recon.config import ReconConfig, available_presets, load_preset
from recon.pipeline import ReconInstance, Reconstruction, reconstruct
from recon.priors.base import Guidance, NoGuidance
from recon.training import ReconDiverged
from recon.views import ReconInputError, Views, Workspace

__all__ = [
    "Guidance",
    "NoGuidance",
    "ReconConfig",
    "ReconDiverged",
    "ReconInputError",
    "ReconInstance",
    "Reconstruction",
    "Views",
    "Workspace",
    "available_presets",
    "load_preset",
    "reconstruct",
]
