"""Zero123 score distillation (Sections 2 and 3.1, Appendix B) from a local diffusers folder.

Both input views condition every novel view: each reference j gives its own guided noise prediction
(CLIP image embedding of the reference with the relative camera, its VAE latent concatenated to the
noisy latent), and the SDS gradients are summed with weights from the L2-normalised inverse of the
angle between the novel and the reference view. The inputs are first cropped from the real camera
to Zero123's narrow-field camera (Appendix E, "Domain adaptation").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from recon.cameras import look_at_viewmat
from recon.config import DiffusionConfig
from recon.priors.base import Guidance
from recon.priors.sds import (
    LatentDiffusion,
    clip_preprocess,
    dtype_of,
    image_stats,
    import_diffusion,
    require_folder,
    sds,
)
from recon.views import Views, Workspace

ZERO123_LAYOUT = {
    "model_index.json": "pipeline index",
    "unet/": "UNet2DConditionModel, 8 input channels (noisy latent + reference latent)",
    "vae/": "AutoencoderKL",
    "image_encoder/": "CLIPVisionModelWithProjection",
    "feature_extractor/": "preprocessor_config.json (CLIP mean, std, size)",
    "scheduler/": "scheduler_config.json (DDIM / PNDM betas)",
    "clip_camera_projection/ | cc_projection/": "Linear(embed + 4 -> cross-attention dim)",
}
VARIANTS = ("zero123", "stable")


# -- the crop from a real camera to Zero123's camera ------------------------------------------------
def zero123_intrinsics(size: int, fov_deg: float) -> np.ndarray:
    """K of Zero123's virtual camera: square, `fov_deg` field of view, centred principal point."""
    f = 0.5 * size / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0.0, size / 2], [0.0, f, size / 2], [0.0, 0.0, 1.0]])


def crop_to_intrinsics(image: Tensor, K: np.ndarray, K_new: np.ndarray, size: int, centre_px=None) -> Tensor:
    """Resample `image` [C,H,W] (camera K) into the camera K_new of size x size with the same pose.

    I_new(i, j) = I((i - c_y') f_y / f_y' + c_y, (j - c_x') f_x / f_x' + c_x) (the appendix's formula,
    in pixel-centre coordinates). With `centre_px` = (u0, v0) the crop is centred there instead of at
    the principal point (a small-angle stand-in for turning the camera towards the object).
    """
    C, H, W = image.shape
    cx, cy = (K[0, 2], K[1, 2]) if centre_px is None else centre_px
    j = torch.arange(size, dtype=torch.float64) + 0.5
    u = (j - K_new[0, 2]) * K[0, 0] / K_new[0, 0] + cx  # real pixel coordinate (continuous, centre = +0.5)
    v = (j - K_new[1, 2]) * K[1, 1] / K_new[1, 1] + cy
    gx = (2 * u / W - 1).float()
    gy = (2 * v / H - 1).float()
    grid = torch.stack(torch.meshgrid(gy, gx, indexing="ij")[::-1], -1)[None]  # [1, size, size, 2] (x, y)
    return F.grid_sample(
        image[None].float(), grid.to(image.device), mode="bilinear", padding_mode="border", align_corners=False
    )[0]


def spherical(eye: np.ndarray, centre: np.ndarray) -> tuple[float, float, float]:
    """(polar from +z, azimuth, radius) of a camera position about `centre` (radians, metres)."""
    d = eye - centre
    r = float(np.linalg.norm(d))
    return math.acos(np.clip(d[2] / r, -1, 1)), math.atan2(d[1], d[0]), r


def camera_embedding(novel: tuple[float, float, float], reference: tuple[float, float, float], variant: str) -> Tensor:
    """Zero123's T: [d polar, sin d azimuth, cos d azimuth, d radius]; Stable-Zero123 puts the reference polar 4th."""
    if variant not in VARIANTS:
        raise ValueError(f"unknown diffusion.zero123_variant {variant!r}; choose one of {VARIANTS}")
    dp, da, dr = novel[0] - reference[0], novel[1] - reference[1], novel[2] - reference[2]
    fourth = reference[0] if variant == "stable" else dr
    return torch.tensor([dp, math.sin(da), math.cos(da), fourth], dtype=torch.float32)


def reference_weights(novel_dir: np.ndarray, reference_dirs: np.ndarray) -> np.ndarray:
    """Per reference: inverse of its angle to the novel view, L2-normalised (the public code's rule)."""
    cos = reference_dirs @ novel_dir / (np.linalg.norm(reference_dirs, axis=1) * np.linalg.norm(novel_dir))
    inv = 1.0 / np.maximum(np.arccos(np.clip(cos, -1, 1)), 1e-3)
    return inv / np.linalg.norm(inv)


class CameraProjection(nn.Module):
    """Linear(CLIP embedding + 4 -> cross-attention dim): the camera-conditioned token."""

    def __init__(self, in_features: int, out_features: int) -> None:
        super().__init__()
        self.proj = nn.Linear(in_features, out_features)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x)

    @classmethod
    def load(cls, folder: Path) -> CameraProjection:
        """From clip_camera_projection/ (keys proj.*) or the community cc_projection/ (keys projection.*)."""
        files = [folder / n for n in ("diffusion_pytorch_model.safetensors", "model.safetensors")]
        files += [folder / n for n in ("diffusion_pytorch_model.bin", "pytorch_model.bin")]
        path = next((f for f in files if f.is_file()), None)
        if path is None:
            raise FileNotFoundError(f"{folder} holds no weights file ({', '.join(f.name for f in files)})")
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            state = load_file(str(path))
        else:
            state = torch.load(path, map_location="cpu", weights_only=True)
        state = {
            k.replace("projection.", "proj.", 1) if k.startswith("projection.") else k: v for k, v in state.items()
        }
        if "proj.weight" not in state:
            raise KeyError(f"{path}: no proj.weight / projection.weight among {sorted(state)}")
        out_f, in_f = state["proj.weight"].shape
        module = cls(in_f, out_f)
        module.load_state_dict(state)
        return module


@dataclass
class Reference:
    """One input view as Zero123 sees it: crop, CLIP embedding, VAE latent and its camera about the scene."""

    image: Tensor  # [3, S, S] in [0, 1], object on white
    embedding: Tensor  # [1, E]
    latent: Tensor  # [1, 4, s, s] unscaled posterior mean
    camera: tuple[float, float, float]  # polar, azimuth, radius about the scene centre
    direction: np.ndarray  # [3] unit, centre -> camera


class Zero123Guidance(Guidance):
    """View-conditioned SDS from both input views (see the module docstring)."""

    name = "zero123"

    def __init__(
        self,
        diffusion: LatentDiffusion,
        image_encoder,
        projection: CameraProjection,
        stats,
        views: Views,
        centre: np.ndarray,
        cfg: DiffusionConfig,
        backend: str,
        generator: torch.Generator,
    ) -> None:
        self.diffusion, self.image_encoder, self.projection = diffusion, image_encoder.eval(), projection.eval()
        self.image_encoder.requires_grad_(False)
        self.projection.requires_grad_(False)
        self.mean, self.std, self.clip_size = stats
        self.cfg, self.backend, self.centre = cfg, backend, centre
        self.rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
        self.noise_generator = torch.Generator().manual_seed(int(self.rng.integers(2**31 - 1)))
        self.calls = 0
        self.references = self._references(views)

    @classmethod
    def load(
        cls,
        folder: str | Path | None,
        views: Views,
        workspace: Workspace,
        cfg: DiffusionConfig,
        backend: str,
        generator: torch.Generator,
    ) -> Zero123Guidance:
        """Load from `folder` (None: $DREAMGRASP_ZERO123) and prepare both input views as references."""
        folder = require_folder(
            None if folder is None else str(folder),
            "DREAMGRASP_ZERO123",
            "zero123_path",
            "Zero123 guidance",
            ZERO123_LAYOUT,
        )
        _, transformers = import_diffusion()
        device, dtype = views.rgb.device, dtype_of(cfg.dtype)
        diffusion = LatentDiffusion.load(folder, device, dtype)
        encoder = transformers.CLIPVisionModelWithProjection.from_pretrained(
            folder / "image_encoder", local_files_only=True, dtype=dtype
        ).to(device)
        proj_dir = folder / "clip_camera_projection"
        proj_dir = proj_dir if proj_dir.is_dir() else folder / "cc_projection"
        projection = CameraProjection.load(proj_dir).to(device=device, dtype=dtype)
        stats = image_stats(folder / "feature_extractor")
        centre = _object_centre(views, workspace)
        return cls(diffusion, encoder, projection, stats, views, centre, cfg, backend, generator)

    @classmethod
    def from_config(
        cls, cfg: DiffusionConfig, views: Views, workspace: Workspace, backend: str, generator: torch.Generator
    ) -> Zero123Guidance:
        return cls.load(cfg.zero123_path, views, workspace, cfg, backend, generator)

    # -- conditioning ---------------------------------------------------------------------------
    def embed(self, images: Tensor) -> Tensor:
        x = clip_preprocess(images, self.mean, self.std, self.clip_size).to(self.diffusion.dtype)
        return self.image_encoder(pixel_values=x).image_embeds.float()

    @torch.no_grad()
    def _references(self, views: Views) -> list[Reference]:
        size = self.cfg.resolution
        K_new = zero123_intrinsics(size, self.cfg.zero123_fov_deg)
        refs = []
        for v in range(views.count):
            K = views.K[v].cpu().double().numpy()
            c2w = views.cam2world[v].cpu().double().numpy()
            cam = np.linalg.inv(c2w) @ np.append(self.centre, 1.0)
            u0 = K[0, 0] * cam[0] / cam[2] + K[0, 2]
            v0 = K[1, 1] * cam[1] / cam[2] + K[1, 2]
            obj = (views.masks[v] > 0).float()[..., None]
            white = views.rgb[v] * obj + (1 - obj)
            image = crop_to_intrinsics(white.permute(2, 0, 1).cpu(), K, K_new, size, (u0, v0)).clamp(0, 1)
            image = image.to(views.rgb.device)
            latent = self.diffusion.encode(image[None], scaled=False)
            eye = c2w[:3, 3]
            refs.append(
                Reference(
                    image,
                    self.embed(image[None]),
                    latent,
                    spherical(eye, self.centre),
                    (eye - self.centre) / np.linalg.norm(eye - self.centre),
                )
            )
        return refs

    def novel_camera(self) -> tuple[Tensor, Tensor, tuple[float, float, float], np.ndarray]:
        """A random camera on the sphere of the references' mean radius, Zero123's intrinsics."""
        lo, hi = np.radians(self.cfg.elevation_range_deg)
        elev = float(self.rng.uniform(lo, hi))
        azim = float(self.rng.uniform(-math.pi, math.pi))
        radius = float(np.mean([r.camera[2] for r in self.references]))
        direction = np.array([math.cos(elev) * math.cos(azim), math.cos(elev) * math.sin(azim), math.sin(elev)])
        eye = self.centre + radius * direction
        viewmat = torch.tensor(look_at_viewmat(eye, self.centre), dtype=torch.float32)[None]
        K = torch.tensor(zero123_intrinsics(self.cfg.resolution, self.cfg.zero123_fov_deg), dtype=torch.float32)[None]
        return viewmat, K, spherical(eye, self.centre), direction

    def sds_image(
        self,
        image: Tensor,
        novel: tuple[float, float, float],
        direction: np.ndarray,
        step: int,
        noise: Tensor | None = None,
    ):
        """SDS of a rendered novel view `image` [1,3,S,S] in [0,1] -> (SDSResult, latents)."""
        d = self.diffusion
        latents, t, noise, z_t = d.noised(image, step, self.cfg, self.noise_generator, noise, self.stage)
        weights = reference_weights(direction, np.stack([r.direction for r in self.references]))
        eps_hat = torch.zeros_like(latents)
        s = self.cfg.zero123_guidance_scale
        with torch.no_grad():
            for w_j, ref in zip(weights, self.references, strict=True):
                T = camera_embedding(novel, ref.camera, self.cfg.zero123_variant).to(latents)[None]
                token = self.projection(torch.cat([ref.embedding, T], -1).to(d.dtype))[:, None].float()  # [1, 1, C]
                x = torch.cat([torch.cat([z_t, ref.latent], 1), torch.cat([z_t, torch.zeros_like(ref.latent)], 1)])
                hidden = torch.cat([token, torch.zeros_like(token)])
                e_cond, e_uncond = d.predict(x, t, hidden).chunk(2)
                eps_hat += float(w_j) * (e_uncond + s * (e_cond - e_uncond))
        # sum_j w_j * w(t) (eps_hat_j - eps) == w(t) (sum_j w_j eps_hat_j - (sum_j w_j) eps)
        total = float(weights.sum())
        result = sds(latents, eps_hat / total, noise, d.alphas_cumprod, t)
        result.loss = result.loss * total
        result.grad = result.grad * total
        return result, latents

    def loss(self, model, render, step: int) -> Tensor:
        viewmat, K, novel, direction = self.novel_camera()
        device = model.means.device
        S = self.cfg.resolution
        out = render(
            model, viewmat.to(device), K.to(device), S, S, self.backend, torch.ones(3, device=device), features=False
        )
        result, _ = self.sds_image(out.rgb.permute(0, 3, 1, 2), novel, direction, step)
        self.calls += 1
        return result.loss

    def summary(self) -> dict:
        cfg = self.cfg
        return {
            "name": self.name,
            "variant": cfg.zero123_variant,
            "guidance_scale": cfg.zero123_guidance_scale,
            "centre": self.centre.tolist(),
            "references": [list(r.camera) for r in self.references],
            "timesteps": self.diffusion.timestep_summary(),
        }


def _object_centre(views: Views, workspace: Workspace) -> np.ndarray:
    """Centre of the objects: the middle of the masks' visual hull inside the workspace (else its centre)."""
    from recon.gaussians import initial_points

    try:
        pts, _ = initial_points(views.to("cpu"), workspace, 2000, "visual_hull", torch.Generator().manual_seed(0))
        lo, hi = np.quantile(pts.numpy(), [0.02, 0.98], axis=0)
        return 0.5 * (lo + hi)
    except ValueError:
        return workspace.centre
