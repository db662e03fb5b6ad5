"""Zero123 and Stable Diffusion folders with random weights, in the diffusers layouts the priors load (no downloads).

For the tests (toy widths, seconds on a CPU) and the GPU benchmark (`benchmarks/gpu_priors.py`: the
full-size Zero123 / SD-1.5 architectures). The real loaders read the folders back; the architectures
are the real ones, only the weights are random (seeded, so a folder is the same every time it is built).
Not for reconstruction: a random prior has nothing to say about objects.

    build_zero123(folder)                      # tiny
    build_text_sd(folder, size="full", dtype=torch.float16)
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch

SIZES = ("tiny", "full")


@dataclass(frozen=True)
class _Widths:
    """Every width and depth that differs between the toy models and the real ones."""

    unet: dict
    vae: dict
    vision: dict
    text: dict
    cross_dim: int  # the UNet's cross-attention width (text hidden size, camera-projection output)
    proj_dim: int  # the CLIP image embedding's width
    clip_size: int  # the image encoder's input size


_TINY = _Widths(
    unet=dict(
        sample_size=8,
        layers_per_block=1,
        block_out_channels=(16, 32),
        down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"),
        up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"),
        attention_head_dim=4,
        norm_num_groups=8,
    ),
    vae=dict(
        block_out_channels=(8, 16),
        layers_per_block=1,
        down_block_types=("DownEncoderBlock2D", "DownEncoderBlock2D"),
        up_block_types=("UpDecoderBlock2D", "UpDecoderBlock2D"),
        norm_num_groups=8,
        sample_size=32,
    ),
    vision=dict(
        hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2, image_size=32, patch_size=8
    ),
    text=dict(
        hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2, max_position_embeddings=16
    ),
    cross_dim=16,
    proj_dim=16,
    clip_size=32,
)

_FULL = _Widths(  # Zero123 / SD-1.5: UNet 320-1280, VAE 128-512, ViT-L/14 image encoder, CLIP ViT-L text encoder
    unet=dict(
        sample_size=32,
        layers_per_block=2,
        block_out_channels=(320, 640, 1280, 1280),
        down_block_types=("CrossAttnDownBlock2D",) * 3 + ("DownBlock2D",),
        up_block_types=("UpBlock2D",) + ("CrossAttnUpBlock2D",) * 3,
        attention_head_dim=8,
    ),
    vae=dict(
        block_out_channels=(128, 256, 512, 512),
        layers_per_block=2,
        down_block_types=("DownEncoderBlock2D",) * 4,
        up_block_types=("UpDecoderBlock2D",) * 4,
        sample_size=256,
    ),
    vision=dict(
        hidden_size=1024,
        intermediate_size=4096,
        num_hidden_layers=24,
        num_attention_heads=16,
        image_size=224,
        patch_size=14,
    ),
    text=dict(
        hidden_size=768,
        intermediate_size=3072,
        num_hidden_layers=12,
        num_attention_heads=12,
        max_position_embeddings=77,
    ),
    cross_dim=768,
    proj_dim=768,
    clip_size=224,
)

# Kept for callers that sized things by the tiny models.
CROSS_DIM = _TINY.cross_dim
PROJ_DIM = _TINY.proj_dim


def _widths(size: str) -> _Widths:
    if size not in SIZES:
        raise ValueError(f"unknown size {size!r}; choose one of {SIZES}")
    return _TINY if size == "tiny" else _FULL


def _unet(in_channels: int, w: _Widths):
    from diffusers import UNet2DConditionModel

    torch.manual_seed(0)
    return UNet2DConditionModel(in_channels=in_channels, out_channels=4, cross_attention_dim=w.cross_dim, **w.unet)


def _vae(w: _Widths):
    from diffusers import AutoencoderKL

    torch.manual_seed(1)
    return AutoencoderKL(in_channels=3, out_channels=3, latent_channels=4, **w.vae)


def _cast(module, dtype: torch.dtype):
    """The module in `dtype` (random weights are made in float32; diffusers warns on a no-op cast)."""
    return module if dtype == torch.float32 else module.to(dtype)


def _scheduler(folder: Path) -> None:
    from diffusers import DDIMScheduler

    DDIMScheduler(
        num_train_timesteps=1000,
        beta_start=0.00085,
        beta_end=0.012,
        beta_schedule="scaled_linear",
        clip_sample=False,
        set_alpha_to_one=False,
    ).save_pretrained(folder / "scheduler")


def _index(folder: Path, name: str, parts: dict[str, list[str]]) -> None:
    (folder / "model_index.json").write_text(json.dumps({"_class_name": name, **parts}, indent=1))


def build_zero123(
    folder: Path,
    projection_name: str = "clip_camera_projection",
    size: str = "tiny",
    dtype: torch.dtype = torch.float32,
) -> Path:
    """A Zero123 folder: 8-channel UNet, VAE, CLIP vision encoder with projection, camera projection.

    projection_name: "clip_camera_projection" (diffusers, keys proj.*) or "cc_projection" (keys projection.*).
    """
    from safetensors.torch import save_file
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    w = _widths(size)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _cast(_unet(8, w), dtype).save_pretrained(folder / "unet")
    _cast(_vae(w), dtype).save_pretrained(folder / "vae")
    torch.manual_seed(2)
    vision = CLIPVisionConfig(projection_dim=w.proj_dim, **w.vision)
    _cast(CLIPVisionModelWithProjection(vision), dtype).save_pretrained(folder / "image_encoder")
    (folder / "feature_extractor").mkdir(exist_ok=True)
    (folder / "feature_extractor" / "preprocessor_config.json").write_text(
        json.dumps(
            {
                "crop_size": {"height": w.clip_size, "width": w.clip_size},
                "size": {"shortest_edge": w.clip_size},
                "image_mean": [0.48145466, 0.4578275, 0.40821073],
                "image_std": [0.26862954, 0.26130258, 0.27577711],
                "image_processor_type": "CLIPImageProcessor",
            }
        )
    )
    _scheduler(folder)
    proj = folder / projection_name
    proj.mkdir(exist_ok=True)
    torch.manual_seed(3)
    linear = torch.nn.Linear(w.proj_dim + 4, w.cross_dim)
    prefix = "proj" if projection_name == "clip_camera_projection" else "projection"
    save_file(
        {f"{prefix}.weight": linear.weight.detach().contiguous(), f"{prefix}.bias": linear.bias.detach()},
        str(proj / "diffusion_pytorch_model.safetensors"),
    )
    (proj / "config.json").write_text(json.dumps({"embedding_dim": w.cross_dim, "additional_embeddings": 4}))
    _index(folder, "Zero1to3StableDiffusionPipeline", {"unet": ["diffusers", "UNet2DConditionModel"]})
    return folder


def _bytes_to_unicode() -> dict[int, str]:
    """GPT-2 / CLIP's reversible byte -> printable unicode map."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return dict(zip(bs, (chr(c) for c in cs), strict=True))


def _tokenizer_files(folder: Path) -> None:
    """vocab.json + merges.txt for a byte-level CLIP BPE: every byte symbol, its </w> form, a few merges."""
    symbols = list(_bytes_to_unicode().values())
    vocab = {s: i for i, s in enumerate(symbols)}
    for s in symbols:
        vocab[s + "</w>"] = len(vocab)
    merges = [("a", "n</w>"), ("o", "f</w>"), ("i", "m"), ("im", "a"), ("s", "i")]
    for a, b in merges:
        vocab[a + b] = len(vocab)
    vocab["<|startoftext|>"] = len(vocab)
    vocab["<|endoftext|>"] = len(vocab)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "vocab.json").write_text(json.dumps(vocab))
    (folder / "merges.txt").write_text("#version: 0.2\n" + "\n".join(f"{a} {b}" for a, b in merges) + "\n")


def build_text_sd(folder: Path, size: str = "tiny", dtype: torch.dtype = torch.float32) -> Path:
    """A text-to-image SD folder: 4-channel UNet, VAE, CLIP text encoder and an offline tokenizer."""
    from transformers import CLIPTextConfig, CLIPTextModel

    w = _widths(size)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    _cast(_unet(4, w), dtype).save_pretrained(folder / "unet")
    _cast(_vae(w), dtype).save_pretrained(folder / "vae")
    _tokenizer_files(folder / "tokenizer")
    vocab_size = len(json.loads((folder / "tokenizer" / "vocab.json").read_text()))
    torch.manual_seed(4)
    bos, eos = vocab_size - 2, vocab_size - 1
    text = CLIPTextConfig(
        vocab_size=vocab_size, projection_dim=w.proj_dim, bos_token_id=bos, eos_token_id=eos, pad_token_id=eos, **w.text
    )
    _cast(CLIPTextModel(text), dtype).save_pretrained(folder / "text_encoder")
    _scheduler(folder)
    _index(folder, "StableDiffusionPipeline", {"unet": ["diffusers", "UNet2DConditionModel"]})
    return folder
