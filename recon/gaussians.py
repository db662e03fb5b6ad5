"""The Gaussian model: parameters, activations, initialisation in the workspace, PLY export."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F
from scipy.spatial import cKDTree
from torch import Tensor, nn

from recon.views import ReconInputError, Views, Workspace

PARAM_NAMES = ("means", "log_scales", "quats", "opacity_logits", "color_logits", "features")
INIT_METHODS = ("visual_hull", "random", "belief")
SH_C0 = 0.28209479177387814  # degree-0 spherical-harmonic constant of the 3DGS PLY layout


class GaussianModel(nn.Module):
    """N Gaussians (means, log-scales, quaternions xyzw, opacity and colour logits, instance features)."""

    def __init__(self, means, log_scales, quats, opacity_logits, color_logits, features) -> None:
        super().__init__()
        self.params = nn.ParameterDict(
            {
                "means": nn.Parameter(means),  # [N, 3]
                "log_scales": nn.Parameter(log_scales),  # [N, 3]
                "quats": nn.Parameter(quats),  # [N, 4] xyzw
                "opacity_logits": nn.Parameter(opacity_logits),  # [N]
                "color_logits": nn.Parameter(color_logits),  # [N, 3]
                "features": nn.Parameter(features),  # [N, D]
            }
        )

    def __len__(self) -> int:
        return self.params["means"].shape[0]

    @property
    def means(self) -> Tensor:
        return self.params["means"]

    @property
    def scales(self) -> Tensor:
        return torch.exp(self.params["log_scales"])

    @property
    def quats(self) -> Tensor:
        return self.params["quats"]

    @property
    def opacities(self) -> Tensor:
        return torch.sigmoid(self.params["opacity_logits"])

    @property
    def colors(self) -> Tensor:
        return torch.sigmoid(self.params["color_logits"])

    @property
    def features(self) -> Tensor:
        """Unit instance features (the paper normalises each Gaussian's feature)."""
        return F.normalize(self.params["features"], dim=-1)

    def subset(self, index: Tensor) -> GaussianModel:
        """A detached copy holding the Gaussians at `index` (a bool mask or indices)."""
        return GaussianModel(*(self.params[k].detach()[index].clone() for k in PARAM_NAMES))

    @staticmethod
    def concat(models: list[GaussianModel]) -> GaussianModel:
        return GaussianModel(*(torch.cat([m.params[k].detach() for m in models]) for k in PARAM_NAMES))

    def save_ply(self, path: str | Path) -> None:
        """Binary PLY in the standard 3DGS layout (x y z, normals, f_dc, opacity, scale, rot wxyz) + feat_i."""
        p = {k: v.detach().cpu().float().numpy() for k, v in self.params.items()}
        n = len(self)
        quats = p["quats"] / np.linalg.norm(p["quats"], axis=1, keepdims=True)
        columns = [
            ("x", p["means"][:, 0]),
            ("y", p["means"][:, 1]),
            ("z", p["means"][:, 2]),
            ("nx", np.zeros(n)),
            ("ny", np.zeros(n)),
            ("nz", np.zeros(n)),
        ]
        rgb = 1.0 / (1.0 + np.exp(-p["color_logits"]))
        columns += [(f"f_dc_{i}", (rgb[:, i] - 0.5) / SH_C0) for i in range(3)]
        columns += [("opacity", p["opacity_logits"])]
        columns += [(f"scale_{i}", p["log_scales"][:, i]) for i in range(3)]
        columns += [(f"rot_{i}", quats[:, j]) for i, j in enumerate((3, 0, 1, 2))]  # 3DGS stores wxyz
        columns += [(f"feat_{i}", p["features"][:, i]) for i in range(p["features"].shape[1])]
        header = ["ply", "format binary_little_endian 1.0", f"element vertex {n}"]
        header += [f"property float {name}" for name, _ in columns] + ["end_header"]
        data = np.stack([np.asarray(c, dtype=np.float32) for _, c in columns], axis=1)
        with open(path, "wb") as f:
            f.write(("\n".join(header) + "\n").encode())
            f.write(data.astype("<f4").tobytes())

    @classmethod
    def load_ply(cls, path: str | Path) -> GaussianModel:
        """Read back what `save_ply` wrote."""
        raw = Path(path).read_bytes()
        end = raw.index(b"end_header\n") + len(b"end_header\n")
        names = [line.split()[-1] for line in raw[:end].decode().splitlines() if line.startswith("property")]
        data = np.frombuffer(raw[end:], dtype="<f4").reshape(-1, len(names))
        col = {name: torch.from_numpy(data[:, i].copy()) for i, name in enumerate(names)}
        stack = lambda keys: torch.stack([col[k] for k in keys], 1)  # noqa: E731
        rgb = stack([f"f_dc_{i}" for i in range(3)]) * SH_C0 + 0.5
        feats = sorted((k for k in col if k.startswith("feat_")), key=lambda k: int(k[5:]))
        return cls(
            stack(["x", "y", "z"]),
            stack([f"scale_{i}" for i in range(3)]),
            stack(["rot_1", "rot_2", "rot_3", "rot_0"]),
            col["opacity"],
            torch.logit(rgb.clamp(1e-4, 1 - 1e-4)),
            stack(feats) if feats else torch.zeros(len(col["x"]), 1),
        )


def project_points(points: Tensor, views: Views) -> tuple[Tensor, Tensor, Tensor]:
    """World points [P,3] -> pixel coords [V,P,2], depth [V,P], inside-frame flags [V,P]."""
    viewmats = views.viewmats
    cam = points[None] @ viewmats[:, :3, :3].transpose(1, 2) + viewmats[:, None, :3, 3]
    z = cam[..., 2]
    uv = cam[..., :2] / z.clamp(min=1e-6)[..., None]
    pix = uv * torch.stack([views.K[:, 0, 0], views.K[:, 1, 1]], -1)[:, None] + views.K[:, None, :2, 2]
    W, H = views.size
    inside = (z > 1e-3) & (pix[..., 0] >= 0) & (pix[..., 0] < W) & (pix[..., 1] >= 0) & (pix[..., 1] < H)
    return pix, z, inside


def initial_points(
    views: Views, workspace: Workspace, count: int, method: str, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """`count` points in the workspace and their colours: inside every view's object masks, or uniform."""
    lower = torch.tensor(workspace.lower, dtype=torch.float32)
    upper = torch.tensor(workspace.upper, dtype=torch.float32)
    if method not in ("visual_hull", "random"):
        raise KeyError(f"unknown model.init {method!r}; choose {', '.join(INIT_METHODS)}")
    kept: list[Tensor] = []
    n_kept, tries = 0, 0
    while n_kept < count and tries < 200:
        tries += 1
        cand = lower + (upper - lower) * torch.rand(max(count * 4, 20000), 3, generator=generator)
        if method == "visual_hull":
            pix, _, inside = project_points(cand, views)
            W, H = views.size
            col = pix[..., 0].long().clamp(0, W - 1)
            row = pix[..., 1].long().clamp(0, H - 1)
            in_mask = torch.stack([views.masks[v, row[v], col[v]] > 0 for v in range(views.count)])
            cand = cand[(inside & in_mask).all(0)]
        kept.append(cand)
        n_kept += len(cand)
    points = torch.cat(kept)[:count]
    if len(points) < min(count, 100):
        raise ReconInputError(
            "the masks' visual hull inside the workspace is (nearly) empty: do the cameras, masks and workspace agree?"
        )
    return points, point_colours(points, views)


def point_colours(points: Tensor, views: Views) -> Tensor:
    """[P, 3] mean input-view colour at each point's projection (0.5 where no view sees it)."""
    pix, _, inside = project_points(points, views)
    W, H = views.size
    col = pix[..., 0].long().clamp(0, W - 1)
    row = pix[..., 1].long().clamp(0, H - 1)
    colours = torch.stack([views.rgb[v, row[v], col[v]] for v in range(views.count)])  # [V, P, 3]
    weight = inside.float()[..., None]
    colours = (colours * weight).sum(0) / weight.sum(0).clamp(min=1)
    return torch.where(weight.sum(0) > 0, colours, torch.full_like(colours, 0.5))


class Solid(Protocol):
    """What `solid_points` reads of a believed solid (`recon.priors.beliefs.Belief` is one)."""

    points: np.ndarray  # [P, 3] surface samples

    def distance_outside(self, points: np.ndarray) -> np.ndarray: ...


def point_labels(points: Tensor, views: Views) -> Tensor:
    """[V, P] the mask id each view sees at each point's projection (-1 outside the view's frame)."""
    pix, _, inside = project_points(points, views)
    W, H = views.size
    col = pix[..., 0].long().clamp(0, W - 1)
    row = pix[..., 1].long().clamp(0, H - 1)
    labels = torch.stack([views.masks[v, row[v], col[v]] for v in range(views.count)])
    return torch.where(inside, labels, torch.full_like(labels, -1))


def solid_points(
    views: Views,
    workspace: Workspace,
    count: int,
    solids: Mapping[int, Solid],
    band: float,
    hull_fraction: float,
    generator: torch.Generator,
) -> tuple[Tensor, Tensor, Tensor, list[int]]:
    """Points on believed solids, topped up from the visual hull: (points, colours, owner [P], ids).

    The surface samples of every solid come first, at most (1 - hull_fraction) x `count` of them (a
    random subset when there are more). The rest come from the visual hull outside the solids: first
    points that every view sees as the same object (that object's own hull, never a ghost) within
    2 x `band` of its solid, or anywhere in it for an object with no solid, owned by that object (where
    a solid misfits a mostly hidden object, or is too thin for a stem); then points within `band` of
    a solid (a handle, a box's corners), owned by the nearest solid. No point starts in the hull's
    ghosts, far along the viewing rays or inside a solid, where the visual-hull init spends most of
    its Gaussians. owner indexes `ids`, the mask ids of the views.
    """
    ids = sorted(int(i) for i in torch.unique(views.masks).tolist() if i > 0)
    with_solid = [i for i in ids if i in solids]
    surface = torch.cat([torch.as_tensor(solids[i].points, dtype=torch.float32) for i in with_solid])
    owner = torch.cat([torch.full((len(solids[i].points),), ids.index(i)) for i in with_solid])
    most = int(round((1.0 - hull_fraction) * count))
    if len(surface) > most:
        pick = torch.randperm(len(surface), generator=generator)[:most]
        surface, owner = surface[pick], owner[pick]
    room = count - len(surface)
    if room > 0:
        hull, _ = initial_points(views, workspace, max(8 * room, 20000), "visual_hull", generator)
        pts = hull.numpy().astype(float)
        dist = np.stack([solids[i].distance_outside(pts) for i in with_solid])  # [S, P]
        near, nearest = dist.min(0), np.asarray(with_solid)[dist.argmin(0)]
        labels = point_labels(hull, views)
        seen = labels >= 0
        first = torch.where(seen, labels, torch.iinfo(labels.dtype).max).min(0).values  # the id some view sees
        same = (seen.any(0) & ((labels == first) | ~seen).all(0)).numpy()  # every view that sees it: one object
        first = first.numpy()
        row = np.searchsorted(with_solid, first).clip(0, len(with_solid) - 1)  # first's solid, where it has one
        has_solid = np.asarray(with_solid)[row] == first
        own_dist = np.where(has_solid, dist[row, np.arange(len(first))], np.inf)
        strict = np.flatnonzero(same & (own_dist > 0) & ((own_dist <= 2 * band) | np.isinf(own_dist)))
        banded = np.flatnonzero(~same & (near > 0) & (near <= band))
        chosen = np.concatenate([strict, banded])[:room]
        chosen_owner = np.concatenate([first[strict], nearest[banded]])[:room]
        surface = torch.cat([surface, hull[chosen]])
        owner = torch.cat([owner, torch.as_tensor([ids.index(int(i)) for i in chosen_owner], dtype=owner.dtype)])
    return surface, point_colours(surface, views), owner, ids


def init_model(
    views: Views, workspace: Workspace, config, generator: torch.Generator, solids: Mapping[int, Solid] | None = None
) -> GaussianModel:
    """A model of `config.num_gaussians` Gaussians (config: ModelConfig) placed by `config.init`.

    init "belief" places them on `solids` (the built-in prior's believed solids, by mask id) and
    starts each instance's features at its own direction of an orthonormal set, so the contrastive
    loss starts from the answer it would reach; without solids it falls back to the visual hull.
    """
    if config.init not in INIT_METHODS:
        raise KeyError(f"unknown model.init {config.init!r}; choose {', '.join(INIT_METHODS)}")
    owner = None
    if config.init == "belief" and solids:
        points, colours, owner, _ = solid_points(
            views, workspace, config.num_gaussians, solids, config.belief_band, config.belief_hull_fraction, generator
        )
    else:
        method = "visual_hull" if config.init == "belief" else config.init
        points, colours = initial_points(views, workspace, config.num_gaussians, method, generator)
    n = len(points)
    dist, _ = cKDTree(points.numpy()).query(points.numpy(), k=min(4, n))
    spacing = torch.from_numpy(dist.reshape(n, -1)[:, 1:].mean(1)).float().clamp(min=1e-4)
    log_scales = torch.log(spacing * config.init_scale_factor)[:, None].repeat(1, 3)
    quats = torch.zeros(n, 4)
    quats[:, 3] = 1.0
    opacity_logits = torch.full((n,), float(np.log(config.init_opacity / (1 - config.init_opacity))))
    color_logits = torch.logit(colours.clamp(0.02, 0.98))
    features = torch.randn(n, config.feature_dim, generator=generator)
    if owner is not None:
        K, D = int(owner.max()) + 1, config.feature_dim
        basis = torch.randn(max(K, D), D, generator=generator)
        directions = torch.linalg.qr(basis.T).Q.T if K <= D else F.normalize(basis, dim=-1)  # [>=K, D] unit rows
        features = directions[owner] + 0.05 * features
    return GaussianModel(points, log_scales, quats, opacity_logits, color_logits, features)
