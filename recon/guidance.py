"""`make_guidance`: the prior for a scene or instance role, by the name a config gives.

The interface is `recon.priors.base.Guidance`; the priors: `NoGuidance` (the CGC baseline), the built-in
shelf prior (`recon.priors.shelf.ShelfPrior`), Zero123 and text-conditioned Stable Diffusion score
distillation (`recon.priors.zero123`, `recon.priors.text`). This module imports the priors; nothing
they import imports it.
"""

from __future__ import annotations

import torch

from recon.priors.base import Guidance, NoGuidance
from recon.priors.shelf import ShelfPrior
from recon.priors.text import TextGuidance
from recon.priors.zero123 import Zero123Guidance

SCENE_GUIDANCES = ("none", "builtin", "zero123")
INSTANCE_GUIDANCES = ("none", "builtin", "text")


def make_guidance(name: str, config=None, views=None, workspace=None, generator=None, role: str = "scene") -> Guidance:
    """The prior `name` for `role` ("scene": coarse + refinement; "instance": refinement per instance).

    config: the ReconConfig; views: the fitted Views; workspace: the Workspace box.
    """
    known = SCENE_GUIDANCES if role == "scene" else INSTANCE_GUIDANCES
    if name not in known:
        key = "guidance" if role == "scene" else "instance_guidance"
        raise KeyError(f"unknown {key} {name!r}; known: {', '.join(known)}")
    if name == "none":
        return NoGuidance()
    generator = generator or torch.Generator().manual_seed(0)
    if name == "builtin":
        return ShelfPrior(config.prior, views, workspace, config.backend, generator)
    if name == "zero123":
        return Zero123Guidance.from_config(config.diffusion, views, workspace, config.backend, generator)
    return TextGuidance.from_config(config.diffusion, config.backend, generator, views.rgb.device)
