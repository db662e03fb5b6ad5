"""Instance-wise text-conditioned score distillation (Section 3.2, Appendix C) from a local SD folder.

Each instance k is rendered alone from a camera on a hemisphere around its bounding-box centre, at a
distance that fits the box in view, and pulled towards "an image of a single {label}" by SDS with
classifier-free guidance scale 10 (the paper's, far below DreamFusion's 100).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from recon.cameras import hemisphere_cameras
from recon.config import DiffusionConfig
from recon.priors.base import Guidance
from recon.priors.sds import LatentDiffusion, dtype_of, import_diffusion, require_folder, sds

TEXT_LAYOUT = {
    "model_index.json": "pipeline index",
    "unet/": "UNet2DConditionModel, 4 input channels",
    "vae/": "AutoencoderKL",
    "text_encoder/": "CLIPTextModel",
    "tokenizer/": "CLIPTokenizer (vocab.json, merges.txt)",
    "scheduler/": "scheduler_config.json",
}


class TextGuidance(Guidance):
    """Text SDS per instance; `instance_loss` is called by the refinement stage."""

    name = "text"

    def __init__(
        self,
        diffusion: LatentDiffusion,
        tokenizer,
        text_encoder,
        cfg: DiffusionConfig,
        backend: str,
        generator: torch.Generator,
    ) -> None:
        self.diffusion, self.tokenizer, self.text_encoder = diffusion, tokenizer, text_encoder.eval()
        self.text_encoder.requires_grad_(False)
        limit = int(text_encoder.config.max_position_embeddings)
        if not getattr(tokenizer, "model_max_length", None) or tokenizer.model_max_length > limit:
            tokenizer.model_max_length = limit  # without tokenizer_config.json it is "infinite"
        self.cfg, self.backend = cfg, backend
        self.rng = np.random.default_rng(int(torch.randint(0, 2**31 - 1, (1,), generator=generator)))
        self.noise_generator = torch.Generator().manual_seed(int(self.rng.integers(2**31 - 1)))
        self._embeddings: dict[str, Tensor] = {}
        self.prompts: dict[int, str] = {}

    @classmethod
    def load(
        cls, folder, cfg: DiffusionConfig, backend: str, generator: torch.Generator, device: torch.device | str = "cpu"
    ) -> TextGuidance:
        """Load from `folder` (None: $DREAMGRASP_TEXT_SD)."""
        folder = require_folder(
            None if folder is None else str(folder),
            "DREAMGRASP_TEXT_SD",
            "text_path",
            "Text-conditioned guidance",
            TEXT_LAYOUT,
        )
        _, transformers = import_diffusion()
        device, dtype = torch.device(device), dtype_of(cfg.dtype)
        diffusion = LatentDiffusion.load(folder, device, dtype)
        tokenizer = transformers.CLIPTokenizer.from_pretrained(folder / "tokenizer", local_files_only=True)
        encoder = transformers.CLIPTextModel.from_pretrained(
            folder / "text_encoder", local_files_only=True, dtype=dtype
        ).to(device)
        return cls(diffusion, tokenizer, encoder, cfg, backend, generator)

    @classmethod
    def from_config(cls, cfg: DiffusionConfig, backend: str, generator: torch.Generator, device="cpu") -> TextGuidance:
        return cls.load(cfg.text_path, cfg, backend, generator, device)

    @torch.no_grad()
    def embed(self, text: str) -> Tensor:
        """[1, L, C] last hidden state of the text encoder for `text` (cached)."""
        if text not in self._embeddings:
            tokens = self.tokenizer(
                [text],
                padding="max_length",
                max_length=self.tokenizer.model_max_length,
                truncation=True,
                return_tensors="pt",
            )
            ids = tokens.input_ids.to(self.diffusion.device)
            self._embeddings[text] = self.text_encoder(input_ids=ids).last_hidden_state.float()
        return self._embeddings[text]

    def prompt(self, label: str) -> str:
        return self.cfg.prompt.format(label=label)

    def sds_image(self, image: Tensor, label: str, step: int, noise: Tensor | None = None):
        """SDS of an instance render `image` [B,3,S,S] in [0,1] towards the prompt -> (SDSResult, latents)."""
        d = self.diffusion
        latents, t, noise, z_t = d.noised(image, step, self.cfg, self.noise_generator, noise, self.stage)
        B = latents.shape[0]
        cond, uncond = self.embed(self.prompt(label)), self.embed("")
        hidden = torch.cat([cond.expand(B, -1, -1), uncond.expand(B, -1, -1)])
        e_cond, e_uncond = d.predict(torch.cat([z_t, z_t]), t, hidden).chunk(2)
        eps_hat = e_uncond + self.cfg.text_guidance_scale * (e_cond - e_uncond)
        return sds(latents, eps_hat, noise, d.alphas_cumprod, t), latents

    def loss(self, model, render, step: int) -> Tensor:
        """An instance-level prior only: nothing to say about the scene as a whole."""
        return model.means.sum() * 0.0

    def instance_loss(self, render_instance, means: Tensor, instance_id: int, label: str, step: int) -> Tensor | None:
        """Render the instance from a hemisphere camera around its box and distil the text prior into it."""
        if len(means) == 0:
            return None
        pts = means.detach().cpu().numpy()
        lo, hi = np.quantile(pts, [0.01, 0.99], axis=0)
        centre, radius = 0.5 * (lo + hi), max(float(0.5 * np.linalg.norm(hi - lo)), 1e-3)
        fov = 40.0
        distance = 1.2 * radius / math.sin(math.radians(fov) / 2)
        lo_e, hi_e = self.cfg.elevation_range_deg
        cams = hemisphere_cameras(centre, distance, 1, self.cfg.resolution, fov, self.rng, (max(lo_e, 0.0), hi_e))
        device = means.device
        out = render_instance(
            cams.viewmats.to(device), cams.Ks.to(device), cams.width, cams.height, torch.ones(3, device=device)
        )
        self.prompts[instance_id] = self.prompt(label)
        result, _ = self.sds_image(out.rgb.permute(0, 3, 1, 2), label, step)
        return result.loss

    def summary(self) -> dict:
        return {
            "name": self.name,
            "guidance_scale": self.cfg.text_guidance_scale,
            "prompts": {str(k): v for k, v in self.prompts.items()},
            "timesteps": self.diffusion.timestep_summary(),
        }
