"""What Zero123 and text score distillation share: local weight folders, the t schedule, the SDS loss.

Weights are only ever read from a local folder in the diffusers layout (`local_files_only`), never
from a hub. A missing folder or sub-folder is an error that names it and the layout expected.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn.functional as F
from torch import Tensor

from recon.priors.base import Stage


class MissingWeightsError(FileNotFoundError):
    """A preset needs diffusion weights that are not where it was told to look."""


def require_folder(path: str | None, env_var: str, key: str, what: str, layout: dict[str, str]) -> Path:
    """The weights folder from the config (or `env_var`), checked against the diffusers `layout`."""
    expected = "\n".join(f"  {name:<26} {desc}" for name, desc in layout.items())
    path = path or os.environ.get(env_var)
    if not path:
        raise MissingWeightsError(
            f"{what} needs local weights: set diffusion.{key} in the preset (or ${env_var}) to a folder in the "
            f"diffusers layout:\n{expected}\nNothing is downloaded; presets ending in _builtin need no weights."
        )
    folder = Path(path).expanduser()
    if not folder.is_dir():
        raise MissingWeightsError(f"{what} weights folder {folder} does not exist; expected the layout:\n{expected}")
    missing = [name for name in layout if "|" not in name and not (folder / name.rstrip("/")).exists()]
    for alternatives in (name for name in layout if "|" in name):
        if not any((folder / a.strip().rstrip("/")).exists() for a in alternatives.split("|")):
            missing.append(alternatives)
    if missing:
        raise MissingWeightsError(
            f"{what} weights folder {folder} lacks {', '.join(missing)}; expected the diffusers layout:\n{expected}"
        )
    return folder


def import_diffusion():
    """diffusers and transformers, or an error that says how to install them."""
    try:
        import diffusers
        import transformers
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "the diffusion priors need diffusers and transformers: pip install -e '.[diffusion]'"
        ) from exc
    return diffusers, transformers


def dtype_of(name: str) -> torch.dtype:
    if name not in ("float32", "float16", "bfloat16"):
        raise ValueError(f"unknown diffusion.dtype {name!r}; choose float32, float16 or bfloat16")
    return getattr(torch, name)


def timestep(call: int, total_calls: int, t_min: float, t_max: float, num_train_timesteps: int) -> int:
    """The deterministic, decreasing t schedule (DreamTime style) in place of uniform sampling.

    t falls from t_max (call 0) to t_min (call total_calls - 1) fast at first and slowly at the end
    (t_max - (t_max - t_min) sqrt(progress)): coarse structure early, detail late.
    """
    progress = min(max(call / max(total_calls - 1, 1), 0.0), 1.0)
    t = t_max - (t_max - t_min) * math.sqrt(progress)
    return int(round(t * (num_train_timesteps - 1)))


@dataclass
class SDSResult:
    loss: Tensor  # 0.5 ||z - stopgrad(z - grad)||^2 / B: dL/dz = grad / B
    grad: Tensor  # [B, C, h, w] w(t) (eps_hat - eps)
    eps_hat: Tensor
    noise: Tensor
    t: int
    weight: float  # w(t) = 1 - alpha_bar_t


def sds(latents: Tensor, eps_hat: Tensor, noise: Tensor, alphas_cumprod: Tensor, t: int) -> SDSResult:
    """Score distillation on latents given the guided noise prediction at timestep t."""
    w = float(1.0 - alphas_cumprod[t])
    grad = torch.nan_to_num(w * (eps_hat.float() - noise.float()))
    target = (latents - grad).detach()
    loss = 0.5 * F.mse_loss(latents, target, reduction="sum") / latents.shape[0]
    return SDSResult(loss, grad, eps_hat, noise, t, w)


def add_noise(latents: Tensor, noise: Tensor, alphas_cumprod: Tensor, t: int) -> Tensor:
    a = alphas_cumprod[t].to(latents)
    return a.sqrt() * latents + (1 - a).sqrt() * noise


def image_stats(folder: Path) -> tuple[list[float], list[float], int]:
    """CLIP image mean, std and input size from feature_extractor/preprocessor_config.json."""
    path = folder / "preprocessor_config.json"
    cfg = json.loads(path.read_text()) if path.is_file() else {}
    mean = cfg.get("image_mean", [0.48145466, 0.4578275, 0.40821073])
    std = cfg.get("image_std", [0.26862954, 0.26130258, 0.27577711])
    crop = cfg.get("crop_size", 224)
    size = crop.get("height", 224) if isinstance(crop, dict) else int(crop)
    return mean, std, size


def clip_preprocess(images: Tensor, mean: list[float], std: list[float], size: int) -> Tensor:
    """[B,3,H,W] in [0,1] -> resized and normalised for a CLIP image encoder, differentiably in torch."""
    x = F.interpolate(images, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    m = torch.tensor(mean, dtype=x.dtype, device=x.device)[None, :, None, None]
    s = torch.tensor(std, dtype=x.dtype, device=x.device)[None, :, None, None]
    return (x - m) / s


class LatentDiffusion:
    """A UNet, VAE and noise schedule loaded from one diffusers folder, used for score distillation."""

    def __init__(self, unet, vae, alphas_cumprod: Tensor, device: torch.device, dtype: torch.dtype) -> None:
        self.unet, self.vae = unet.eval(), vae.eval()
        for module in (self.unet, self.vae):
            module.requires_grad_(False)
        self.alphas_cumprod = alphas_cumprod.to(device=device, dtype=torch.float32)
        self.scaling = float(getattr(vae.config, "scaling_factor", 0.18215))
        self.device, self.dtype = device, dtype
        self.timesteps: dict[str, list[int]] = {}  # per stage name, the t of every call

    @classmethod
    def load(cls, folder: Path, device: torch.device, dtype: torch.dtype) -> LatentDiffusion:
        diffusers, _ = import_diffusion()
        unet = diffusers.UNet2DConditionModel.from_pretrained(folder / "unet", local_files_only=True, torch_dtype=dtype)
        vae = diffusers.AutoencoderKL.from_pretrained(folder / "vae", local_files_only=True, torch_dtype=dtype)
        scheduler = diffusers.DDIMScheduler.from_pretrained(folder / "scheduler", local_files_only=True)
        return cls(unet.to(device), vae.to(device), scheduler.alphas_cumprod, device, dtype)

    def timestep_summary(self) -> dict[str, list[int]]:
        """Per stage: [t of its first call, t of its last call, calls] (what the schedule did)."""
        return {name: [ts[0], ts[-1], len(ts)] for name, ts in self.timesteps.items()}

    @property
    def num_train_timesteps(self) -> int:
        return len(self.alphas_cumprod)

    def encode(self, images: Tensor, scaled: bool = True) -> Tensor:
        """[B,3,H,W] in [0,1] -> VAE latents (posterior mean; times the scaling factor when `scaled`)."""
        z = self.vae.encode((images * 2 - 1).to(self.dtype)).latent_dist.mean.float()
        return z * self.scaling if scaled else z

    def noised(
        self,
        images: Tensor,
        call: int,
        cfg,
        generator: torch.Generator,
        noise: Tensor | None = None,
        stage: Stage | None = None,
    ):
        """Encode `images`, pick t from the schedule (cfg: DiffusionConfig) and noise the latents.

        With a `stage` (Guidance.begin_stage), t anneals from t_max to t_min over that stage's iterations
        (`call` is the step counted across stages); without one, over cfg.schedule_steps calls from step 0.
        Returns (latents with the encoder's graph, t, noise, z_t).
        """
        latents = self.encode(images)
        if stage is None:
            t = timestep(call, cfg.schedule_steps, cfg.t_min, cfg.t_max, self.num_train_timesteps)
        else:
            t = timestep(call - stage.first_step, stage.iterations, cfg.t_min, cfg.t_max, self.num_train_timesteps)
        self.timesteps.setdefault("-" if stage is None else stage.name, []).append(t)
        if noise is None:
            noise = torch.randn(latents.shape, generator=generator).to(latents)
        return latents, t, noise, add_noise(latents, noise, self.alphas_cumprod, t)

    @torch.no_grad()
    def predict(self, z_t: Tensor, t: int, hidden: Tensor) -> Tensor:
        ts = torch.full((z_t.shape[0],), t, device=z_t.device, dtype=torch.long)
        return self.unet(z_t.to(self.dtype), ts, encoder_hidden_states=hidden.to(self.dtype)).sample.float()
