"""The one place where an env observation becomes reconstruction input.

Used by `ReconPerception` and the recognition benchmark alike, so both hand recon the same
views, labels and workspace: the shelf's inner space is the workspace, and only instances that
some view shows get a label (a labelled object hidden in both views is skipped, not an error).

Instances are named canonically (`canonical_names`): by where their masks lie, not by the ids the observation
gave them, so the reconstruction's random draws and the planners' grasp order follow the scene, never its
naming. The simulator's masks and the RGB segmenter's then give recon the same input wherever they agree.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class ReconInput:
    """Arguments of `recon.reconstruct(views, labels, workspace, ...)` built from one observation."""

    views: dict[str, np.ndarray]  # rgb [V,H,W,3] uint8, masks [V,H,W], K [V,3,3], cam2world [V,4,4]
    labels: dict[int, str]  # instance id -> text label, for every id some view shows
    workspace: tuple[np.ndarray, np.ndarray]  # (lower[3], upper[3]) world box
    hidden: list[int]  # labelled ids no view shows: the observation's ids (they get no canonical id)
    source_ids: dict[int, int] = field(default_factory=dict)  # canonical id -> the observation's id for it

    def source_id(self, instance_id: int) -> int:
        """The observation's id (the env's with masks, the association's from RGB) of a canonical id; an id the
        input does not hold raises, so that a missed translation cannot pass through."""
        if instance_id not in self.source_ids:
            raise KeyError(f"instance {instance_id} has no observation id; the input maps {sorted(self.source_ids)}")
        return self.source_ids[instance_id]


def canonical_names(masks: np.ndarray, reference: int = 0) -> dict[int, int]:
    """Observation id -> canonical id 1..N, from the masks' geometry alone.

    Instances the reference view shows come first, left to right by their mask's centroid there (then top to
    bottom); then those only another view shows, likewise in the first view that shows them. Any permutation of
    the input ids gives the same canonical masks. masks [V,H,W] int, ids shared across views, 0 = background.
    """
    masks = np.asarray(masks)
    order = [reference] + [v for v in range(len(masks)) if v != reference]
    keys: dict[int, tuple[int, float, float]] = {}
    for rank, v in enumerate(order):
        flat = masks[v].astype(np.int64).ravel()
        count = np.bincount(flat)
        rows, cols = np.divmod(np.arange(flat.size), masks[v].shape[1])
        sum_u, sum_v = np.bincount(flat, weights=cols), np.bincount(flat, weights=rows)
        for i in np.flatnonzero(count):
            if i > 0 and int(i) not in keys:
                keys[int(i)] = (rank, sum_u[i] / count[i], sum_v[i] / count[i])
    return {i: k + 1 for k, i in enumerate(sorted(keys, key=keys.get))}


def renamed_masks(masks: np.ndarray, names: dict[int, int]) -> np.ndarray:
    """masks with every id i replaced by names[i] (0 stays background)."""
    masks = np.asarray(masks)
    lut = np.zeros(int(masks.max(initial=0)) + 1, dtype=masks.dtype)
    for i, j in names.items():
        lut[i] = j
    return lut[masks]


def recon_input(obs: dict, info: dict, segmenter=None) -> ReconInput:
    """Views, labels and workspace of an observation.

    With `obs_mode="rgb+masks"` the simulator's masks and `info["labels"]` are used (the paper's simulation
    setting). With `obs_mode="rgb"` (no masks in the observation) `segmenter` (default `ShelfSegmenter`)
    segments the two images, `recon.association` gives the views' instances shared ids, and the labels are
    perception's own guesses: nothing of the simulator's ids or labels is read. Either way the instances are
    renamed canonically (`canonical_names`); `source_ids` maps the new ids back to the observation's.
    """
    lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)
    if "masks" not in obs:
        from agents.perception.segmentation import perceive_views

        seen = perceive_views(obs, info, segmenter)
        if not seen.labels:
            raise ValueError(f"segmenter {seen.segmenter!r} found no object in either view")
        masks, labels, hidden = seen.masks, seen.labels, []
    else:
        masks = np.asarray(obs["masks"])
        present = sorted(set(np.unique(masks).tolist()) - {0})
        known = {int(i): str(v) for i, v in info.get("labels", {}).items()}
        labels = {i: known.get(i, "object") for i in present}
        hidden = sorted(i for i in known if i not in labels)
    names = canonical_names(masks)
    views = {
        "rgb": obs["rgb"],
        "masks": renamed_masks(masks, names),
        "K": obs["intrinsic_cv"],
        "cam2world": obs["cam2world"],
    }
    labels = {names[i]: labels[i] for i in sorted(labels, key=names.get)}
    return ReconInput(views, labels, (lower, upper), hidden, {j: i for i, j in names.items()})


def carved_points(given: ReconInput, instance_id: int, step: float = 0.01) -> np.ndarray:
    """Workspace points (a `step` grid) where instance `instance_id` may be, from the masks alone.

    A point stays when every view shows it on the instance or on an object that could hide it, and some
    view shows it on the instance: the two-view hull of the instance, occlusion allowed. [N,3]
    """
    lo, hi = given.workspace
    axes = [np.arange(a + step / 2, b, step) for a, b in zip(lo, hi, strict=True)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    keep = np.ones(len(pts), bool)
    seen = np.zeros(len(pts), bool)
    masks = np.asarray(given.views["masks"])
    for K, c2w, mask in zip(given.views["K"], given.views["cam2world"], masks, strict=True):
        w2c = np.linalg.inv(np.asarray(c2w, dtype=float))
        cam = pts @ w2c[:3, :3].T + w2c[:3, 3]
        z = np.maximum(cam[:, 2], 1e-6)
        u = np.floor(K[0, 0] * cam[:, 0] / z + K[0, 2]).astype(int)
        v = np.floor(K[1, 1] * cam[:, 1] / z + K[1, 2]).astype(int)
        inside = (cam[:, 2] > 0) & (u >= 0) & (v >= 0) & (u < mask.shape[1]) & (v < mask.shape[0])
        label = np.zeros(len(pts), mask.dtype)
        label[inside] = mask[v[inside], u[inside]]
        keep &= inside & (label > 0)
        seen |= label == instance_id
    return pts[keep & seen]
