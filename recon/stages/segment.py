"""3D instance segmentation from the learned features (Section 3.2) and mask matching (Appendix C)."""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from scipy.optimize import linear_sum_assignment

from recon.config import SegmentationConfig
from recon.gaussians import GaussianModel
from recon.views import Views


@dataclass
class Segmentation:
    """Instance k: its id, label, mean feature and the Gaussians assigned to it."""

    instance_ids: list[int]
    labels: dict[int, str]
    mean_features: torch.Tensor  # [K, D] unit
    assignment: torch.Tensor  # [N] index into instance_ids, -1 = none
    # Per view: mask id -> instance id (the matching), and mask ids left unmatched.
    matching: list[dict[int, int]] = field(default_factory=list)
    unmatched: list[list[int]] = field(default_factory=list)

    def members(self, instance_id: int) -> torch.Tensor:
        return self.assignment == self.instance_ids.index(instance_id)


def mask_mean_features(feature_image: torch.Tensor, mask: torch.Tensor) -> dict[int, torch.Tensor]:
    """Unit mean of the normalised rendered features over each mask id > 0."""
    f = F.normalize(feature_image, dim=-1)
    return {int(i): F.normalize(f[mask == i].mean(0), dim=0) for i in torch.unique(mask).tolist() if i != 0}


def match_masks(
    reference: dict[int, torch.Tensor], other: dict[int, torch.Tensor], max_distance: float
) -> tuple[dict[int, int], list[int]]:
    """Bipartite matching of another view's masks to the reference instances by mean-feature distance."""
    ref_ids, oth_ids = list(reference), list(other)
    if not ref_ids or not oth_ids:
        return {}, oth_ids
    cost = torch.cdist(torch.stack([other[i] for i in oth_ids]), torch.stack([reference[i] for i in ref_ids]))
    rows, cols = linear_sum_assignment(cost.cpu().numpy())
    mapping = {oth_ids[r]: ref_ids[c] for r, c in zip(rows, cols, strict=True) if cost[r, c] <= max_distance}
    return mapping, [i for i in oth_ids if i not in mapping]


@torch.no_grad()
def segment(
    model: GaussianModel, views: Views, labels: dict[int, str], config: SegmentationConfig, backend: str
) -> Segmentation:
    """Assign Gaussians to instances by cosine similarity to the mask-mean features of a representative view."""
    from recon.render import render_model

    W, H = views.size
    out = render_model(model, views.viewmats, views.K, W, H, backend)
    rep = config.representative_view
    if not 0 <= rep < views.count:
        raise ValueError(f"segmentation.representative_view {rep} is not one of the {views.count} views")
    reference = mask_mean_features(out.features[rep], views.masks[rep])
    matching: list[dict[int, int]] = []
    unmatched: list[list[int]] = []
    instances = dict(reference)
    for v in range(views.count):
        if v == rep:
            matching.append({i: i for i in reference})
            unmatched.append([])
            continue
        means = mask_mean_features(out.features[v], views.masks[v])
        mapping, left = match_masks(reference, means, config.match_max_distance)
        for i in left:  # an object the representative view does not show becomes an instance of its own
            if i not in instances:
                instances[i] = means[i]
                mapping[i] = i
        matching.append(mapping)
        unmatched.append([i for i in left if mapping.get(i) != i])
    ids = sorted(instances)
    mean_features = torch.stack([instances[i] for i in ids])
    sim = model.features @ mean_features.T  # [N, K]
    best, arg = sim.max(dim=1)
    ok = (best >= config.similarity_threshold) & (model.opacities >= config.min_opacity)
    assignment = torch.where(ok, arg, torch.full_like(arg, -1))
    return Segmentation(ids, {i: labels.get(i, "object") for i in ids}, mean_features, assignment, matching, unmatched)
