"""The prior interface the stages and `reconstruct` call: `Guidance`, and `NoGuidance` (no prior, the CGC baseline).

A prior acts at scene level (`loss`, in the coarse and refinement stages), per instance (`instance_loss`,
in the refinement stage), or both. Everything but `loss` has a default that does nothing, so a prior
overrides only what it supplies:

- `loss(model, render, step)`: a scalar on renders of the whole model from novel views;
  `render(model, viewmats, Ks, width, height, backend, background=None, features=True)` is
  `recon.render.render_model`;
- `instance_loss(render_instance, means, instance_id, label, step)`: a scalar for one instance, or None
  when the prior has nothing to say about it;
- `prepare(model, step)`: called once per refinement iteration before the instance losses;
- `summary()`: what the prior ran with, recorded in the reconstruction's summary (None: nothing);
- `fallback_mesh(instance_id, model, step)`: a mesh standing in for an instance the Gaussians lost
  (None: the instance stays lost).

- `begin_stage(name, first_step, iterations)`: called by each stage before its first iteration; a prior
  whose schedule should span the stage it runs in (the SDS timestep) reads `self.stage`.

`step` counts iterations across both stages (the built-in prior's `start` is counted so).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import trimesh
from torch import Tensor

from recon.gaussians import GaussianModel


@dataclass(frozen=True)
class Stage:
    """The stage a prior is called in: its name, its first step (counted across stages) and its iterations."""

    name: str
    first_step: int
    iterations: int


class Guidance(ABC):
    """A prior on unseen views; see the module docstring for when each method is called."""

    name: str = "guidance"
    stage: Stage | None = None  # set by begin_stage

    def begin_stage(self, name: str, first_step: int, iterations: int) -> None:
        """Called by a stage before its first iteration (the steps it passes are first_step + its own count)."""
        self.stage = Stage(name, first_step, iterations)

    @abstractmethod
    def loss(self, model: GaussianModel, render: Callable, step: int) -> Tensor:
        """Scene-level loss (0 when the prior has nothing to say at this step)."""

    def instance_loss(
        self, render_instance: Callable, means: Tensor, instance_id: int, label: str, step: int
    ) -> Tensor | None:
        """Instance-level loss; `render_instance(viewmats, Ks, width, height, background=None)` renders it alone."""
        return None

    def prepare(self, model: GaussianModel, step: int) -> None:
        """Called once per refinement iteration, before the instance losses."""
        return None

    def summary(self) -> dict[str, Any] | None:
        """What the prior ran with (recorded with the results), or None."""
        return None

    def fallback_mesh(self, instance_id: int, model: GaussianModel, step: int) -> trimesh.Trimesh | None:
        """A mesh for an instance whose Gaussians left no surface, or None."""
        return None


class NoGuidance(Guidance):
    """No prior: the coarse stage fits the input views alone (the CGC baseline)."""

    name = "none"

    def loss(self, model: GaussianModel, render: Callable, step: int) -> Tensor:
        return model.means.sum() * 0.0
