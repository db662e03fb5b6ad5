"""Input of a reconstruction: posed RGB views with instance masks, checked and resized."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F


class ReconInputError(ValueError):
    """The views, labels or workspace handed to `reconstruct` are not usable; the message says why."""


@dataclass
class Workspace:
    """Axis-aligned box (world frame, metres) that holds every object to reconstruct."""

    lower: np.ndarray  # [3]
    upper: np.ndarray  # [3]

    @classmethod
    def from_any(cls, workspace) -> Workspace:
        if isinstance(workspace, Workspace):
            return workspace
        if isinstance(workspace, dict):
            lower, upper = workspace.get("lower", workspace.get("min")), workspace.get("upper", workspace.get("max"))
        else:
            lower, upper = workspace
        lower, upper = np.asarray(lower, dtype=float).reshape(-1), np.asarray(upper, dtype=float).reshape(-1)
        if lower.shape != (3,) or upper.shape != (3,):
            raise ReconInputError("workspace needs 3-vectors lower and upper")
        if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
            raise ReconInputError("workspace bounds contain NaN or inf")
        if np.any(upper <= lower):
            raise ReconInputError(f"workspace upper {upper.tolist()} must exceed lower {lower.tolist()} on every axis")
        return cls(lower, upper)

    @property
    def centre(self) -> np.ndarray:
        return 0.5 * (self.lower + self.upper)

    @property
    def extent(self) -> float:
        return float(np.linalg.norm(self.upper - self.lower))

    def as_dict(self) -> dict:
        return {"lower": self.lower.tolist(), "upper": self.upper.tolist()}


@dataclass
class Views:
    """V posed views: rgb [V,H,W,3] in [0,1], masks [V,H,W] int64 (0 = background), K [V,3,3], cam2world [V,4,4]."""

    rgb: torch.Tensor
    masks: torch.Tensor
    K: torch.Tensor
    cam2world: torch.Tensor

    @property
    def count(self) -> int:
        return self.rgb.shape[0]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return self.rgb.shape[2], self.rgb.shape[1]

    @property
    def viewmats(self) -> torch.Tensor:
        return torch.linalg.inv(self.cam2world)

    def to(self, device) -> Views:
        return Views(self.rgb.to(device), self.masks.to(device), self.K.to(device), self.cam2world.to(device))

    def resized(self, long_side: int) -> Views:
        """Images resized so the long side is `long_side` (area for RGB, nearest for masks), K scaled."""
        W, H = self.size
        scale = long_side / max(W, H)
        if abs(scale - 1.0) < 1e-9:
            return self
        w, h = max(1, round(W * scale)), max(1, round(H * scale))
        rgb = F.interpolate(self.rgb.permute(0, 3, 1, 2), size=(h, w), mode="area" if scale < 1 else "bilinear")
        masks = F.interpolate(self.masks[:, None].float(), size=(h, w), mode="nearest-exact")[:, 0].long()
        K = self.K.clone()
        K[:, 0] *= w / W
        K[:, 1] *= h / H
        return Views(rgb.permute(0, 2, 3, 1).contiguous(), masks, K, self.cam2world)


def _is_rigid(T: np.ndarray, atol: float = 1e-4) -> bool:
    R = T[:3, :3]
    return (
        np.allclose(R.T @ R, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
        and np.allclose(T[3], [0, 0, 0, 1], atol=atol)
    )


def make_views(views, labels: dict[int, str]) -> tuple[Views, dict[int, str]]:
    """Check and convert user input (dict or Views, numpy or torch) -> Views (float32) and int-keyed labels."""
    if isinstance(views, Views):
        data = {"rgb": views.rgb, "masks": views.masks, "K": views.K, "cam2world": views.cam2world}
    elif isinstance(views, dict):
        missing = [k for k in ("rgb", "masks", "K", "cam2world") if k not in views]
        if missing:
            raise ReconInputError(f"views is missing {missing}; it needs rgb, masks, K and cam2world")
        data = views
    else:
        raise ReconInputError(f"views must be a dict or Views, got {type(views).__name__}")
    arr = {k: np.asarray(v.detach().cpu() if isinstance(v, torch.Tensor) else v) for k, v in data.items()}
    rgb, masks, K, c2w = arr["rgb"], arr["masks"], arr["K"], arr["cam2world"]
    if rgb.ndim == 3:  # a single view without the batch axis
        rgb, masks, K, c2w = rgb[None], masks[None], K[None], c2w[None]
    if rgb.ndim != 4 or rgb.shape[-1] != 3:
        raise ReconInputError(f"rgb must be [V,H,W,3], got shape {rgb.shape}")
    V, H, W = rgb.shape[:3]
    if V < 1:
        raise ReconInputError("at least one view is needed, got none")
    if masks.shape != (V, H, W):
        raise ReconInputError(f"masks must be [V,H,W] = {(V, H, W)} like rgb, got {masks.shape}")
    if K.shape != (V, 3, 3):
        raise ReconInputError(f"K must be [V,3,3] = {(V, 3, 3)}, got {K.shape}")
    if c2w.shape != (V, 4, 4):
        raise ReconInputError(f"cam2world must be [V,4,4] = {(V, 4, 4)}, got {c2w.shape}")
    for name, a in (("rgb", rgb), ("K", K), ("cam2world", c2w)):
        if not np.all(np.isfinite(a.astype(float))):
            raise ReconInputError(f"{name} contains NaN or inf")
    if not np.issubdtype(masks.dtype, np.integer):
        if not np.all(np.isfinite(masks)) or np.any(masks != np.round(masks)):
            raise ReconInputError("masks must hold integer instance ids")
        masks = masks.astype(np.int64)
    if masks.min() < 0:
        raise ReconInputError("masks hold negative ids; 0 is background, instances are positive")
    rgb = rgb.astype(np.float32)
    if rgb.max() > 1.0 + 1e-6:
        if rgb.max() > 255.0 + 1e-6 or rgb.min() < 0:
            raise ReconInputError("rgb must be uint8 in [0,255] or float in [0,1]")
        rgb = rgb / 255.0
    for v in range(V):
        if not _is_rigid(c2w[v]):
            raise ReconInputError(f"cam2world of view {v} is not a rigid transform (orthonormal rotation, det +1)")
        if K[v, 0, 0] <= 0 or K[v, 1, 1] <= 0 or not np.allclose(K[v, 2], [0, 0, 1]):
            raise ReconInputError(f"K of view {v} is not an intrinsic matrix (fx, fy > 0, last row 0 0 1)")
    labels = {int(k): str(v) for k, v in (labels or {}).items()}
    present = sorted(set(np.unique(masks).tolist()) - {0})
    if not present:
        raise ReconInputError("every mask is empty: no instance to reconstruct")
    unlabeled = [i for i in present if i not in labels]
    if labels and unlabeled:
        raise ReconInputError(f"mask ids {unlabeled} have no label (labels cover {sorted(labels)})")
    absent = [i for i in labels if i not in present]
    if absent:
        raise ReconInputError(f"instances {absent} are labelled but their masks are empty in every view")
    if not labels:
        labels = {i: "object" for i in present}
    out = Views(
        torch.from_numpy(rgb),
        torch.from_numpy(masks.astype(np.int64)),
        torch.from_numpy(K.astype(np.float32)),
        torch.from_numpy(c2w.astype(np.float32)),
    )
    return out, labels
