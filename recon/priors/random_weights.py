"""Tiny randomly initialised Zero123 and Stable Diffusion folders in the diffusers layouts (no downloads).

The real loading code reads them back; the architectures are the real ones at toy widths.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

CROSS_DIM = 16
PROJ_DIM = 16


def _unet(in_channels: int):
    from diffusers import UNet2DConditionModel

    torch.manual_seed(0)
    return UNet2DConditionModel(
        sample_size=8, in_channels=in_channels, out_channels=4, layers_per_block=1,
        block_out_channels=(16, 32), down_block_types=("CrossAttnDownBlock2D", "DownBlock2D"),
        up_block_types=("UpBlock2D", "CrossAttnUpBlock2D"), cross_attention_dim=CROSS_DIM,
        attention_head_dim=4, norm_num_groups=8,
    )  # fmt: skip


def _vae():
    from diffusers import AutoencoderKL

    torch.manual_seed(1)
    return AutoencoderKL(
        in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(8, 16), layers_per_block=1,
        down_block_types=("DownEncoderBlock2D", "DownEncoderBlock2D"),
        up_block_types=("UpDecoderBlock2D", "UpDecoderBlock2D"), norm_num_groups=8, sample_size=32,
    )  # fmt: skip


def _scheduler(folder: Path) -> None:
    from diffusers import DDIMScheduler

    DDIMScheduler(num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                  clip_sample=False, set_alpha_to_one=False).save_pretrained(folder / "scheduler")  # fmt: skip


def _index(folder: Path, name: str, parts: dict[str, list[str]]) -> None:
    (folder / "model_index.json").write_text(json.dumps({"_class_name": name, **parts}, indent=1))


def build_zero123(folder: Path, projection_name: str = "clip_camera_projection") -> Path:
    """A Zero123 folder: 8-channel UNet, VAE, CLIP vision encoder with projection, camera projection."""
    from safetensors.torch import save_file
    from transformers import CLIPVisionConfig, CLIPVisionModelWithProjection

    folder.mkdir(parents=True, exist_ok=True)
    _unet(8).save_pretrained(folder / "unet")
    _vae().save_pretrained(folder / "vae")
    torch.manual_seed(2)
    vision = CLIPVisionConfig(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2,
                              image_size=32, patch_size=8, projection_dim=PROJ_DIM)  # fmt: skip
    CLIPVisionModelWithProjection(vision).save_pretrained(folder / "image_encoder")
    (folder / "feature_extractor").mkdir(exist_ok=True)
    (folder / "feature_extractor" / "preprocessor_config.json").write_text(json.dumps({
        "crop_size": {"height": 32, "width": 32}, "size": {"shortest_edge": 32},
        "image_mean": [0.48145466, 0.4578275, 0.40821073], "image_std": [0.26862954, 0.26130258, 0.27577711],
        "image_processor_type": "CLIPImageProcessor",
    }))  # fmt: skip
    _scheduler(folder)
    proj = folder / projection_name
    proj.mkdir(exist_ok=True)
    torch.manual_seed(3)
    linear = torch.nn.Linear(PROJ_DIM + 4, CROSS_DIM)
    prefix = "proj" if projection_name == "clip_camera_projection" else "projection"
    save_file({f"{prefix}.weight": linear.weight.detach().contiguous(), f"{prefix}.bias": linear.bias.detach()},
              str(proj / "diffusion_pytorch_model.safetensors"))  # fmt: skip
    (proj / "config.json").write_text(json.dumps({"embedding_dim": CROSS_DIM, "additional_embeddings": 4}))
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


def build_text_sd(folder: Path) -> Path:
    """A text-to-image SD folder: 4-channel UNet, VAE, CLIP text encoder and an offline tokenizer."""
    from transformers import CLIPTextConfig, CLIPTextModel

    folder.mkdir(parents=True, exist_ok=True)
    _unet(4).save_pretrained(folder / "unet")
    _vae().save_pretrained(folder / "vae")
    _tokenizer_files(folder / "tokenizer")
    vocab_size = len(json.loads((folder / "tokenizer" / "vocab.json").read_text()))
    torch.manual_seed(4)
    bos, eos = vocab_size - 2, vocab_size - 1
    text = CLIPTextConfig(vocab_size=vocab_size, hidden_size=CROSS_DIM, intermediate_size=32, num_hidden_layers=1,
                          num_attention_heads=2, max_position_embeddings=16, projection_dim=PROJ_DIM,
                          bos_token_id=bos, eos_token_id=eos, pad_token_id=eos)  # fmt: skip
    CLIPTextModel(text).save_pretrained(folder / "text_encoder")
    _scheduler(folder)
    _index(folder, "StableDiffusionPipeline", {"unet": ["diffusers", "UNet2DConditionModel"]})
    return folder
