"""The one place where an env observation becomes reconstruction input.

Used by `ReconPerception` and the recognition benchmark alike, so both hand recon the same
views, labels and workspace: the shelf's inner space is the workspace, and only instances that
some view shows get a label (a labelled object hidden in both views is skipped, not an error).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ReconInput:
    """Arguments of `recon.reconstruct(views, labels, workspace, ...)` built from one observation."""

    views: dict[str, np.ndarray]  # rgb [V,H,W,3] uint8, masks [V,H,W], K [V,3,3], cam2world [V,4,4]
    labels: dict[int, str]  # instance id -> text label, for every id some view shows
    workspace: tuple[np.ndarray, np.ndarray]  # (lower[3], upper[3]) world box
    hidden: list[int]  # labelled ids that no view shows


def recon_input(obs: dict, info: dict) -> ReconInput:
    """Views, labels and workspace of an observation taken with `obs_mode="rgb+masks"`."""
    if "masks" not in obs:
        raise ValueError("reconstruction needs instance masks in the observation (obs_mode='rgb+masks')")
    lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)
    views = {"rgb": obs["rgb"], "masks": obs["masks"], "K": obs["intrinsic_cv"], "cam2world": obs["cam2world"]}
    present = sorted(set(np.unique(obs["masks"]).tolist()) - {0})
    known = {int(i): str(v) for i, v in info.get("labels", {}).items()}
    labels = {i: known.get(i, "object") for i in present}
    hidden = sorted(i for i in known if i not in labels)
    return ReconInput(views, labels, (lower, upper), hidden)
