"""CLIP from a local weights folder: image crops of segmented instances and a phrase, embedded and compared.

`ClipScorer(folder)` loads CLIP in the Hugging Face layout (`config.json` + `model.safetensors` or
`pytorch_model.bin`, and the tokenizer's `tokenizer.json` or `vocab.json` + `merges.txt`, as
`openai/clip-vit-base-patch32` is published) through `transformers.CLIPModel` and `CLIPTokenizer`, the `[clip]`
extra. Nothing is downloaded: a missing folder or missing files is a one-line error naming the folder.
Not open_clip: it imports torchvision, whose PyPI wheels do not import beside this project's pinned CPU torch;
for the same reason the crops are resized and normalised here in torch, not by a torchvision transform.

`instance_crops` cuts each instance out of the view where it shows most: its mask's bounding box with a margin,
the pixels outside the mask set to CLIP's mean colour (zero after normalisation), padded square.
`agents.perception.target.ClipResolver` picks the instance whose crop is nearest the prompt.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from agents.perception.weights import check_weights_folder

TOKENIZER_FILES = (("tokenizer.json",), ("vocab.json", "merges.txt"))
CLIP_MEAN = (0.48145466, 0.4578275, 0.40821073)  # CLIP's normalisation (its preprocessor_config.json has them too)
CLIP_STD = (0.26862954, 0.26130258, 0.27577711)


class ClipWeightsError(FileNotFoundError):
    """The CLIP weights folder is missing or incomplete; the message names it."""


def check_clip_folder(folder: str | Path) -> Path:
    """The folder, if it holds a CLIP model and tokenizer in the Hugging Face layout and transformers imports; a
    one-line error otherwise (no model is loaded: a run checks this before its first episode)."""
    folder = check_weights_folder(folder, "CLIP", "openai/clip-vit-*", ClipWeightsError)
    if not any(all((folder / f).is_file() for f in files) for files in TOKENIZER_FILES):
        raise ClipWeightsError(
            f"CLIP weights folder {folder} lacks the tokenizer: tokenizer.json, or vocab.json and merges.txt"
        )
    try:
        import transformers  # noqa: F401
    except ImportError as err:
        raise ImportError(f"the CLIP resolver needs transformers: pip install 'dreamgrasp[clip]' ({err})") from None
    return folder


def load_clip(folder: str | Path, device: str = "cpu"):
    """(CLIPModel, tokenizer, (mean, std)) from a local folder in the Hugging Face layout; one-line errors otherwise.
    The normalisation is the folder's preprocessor_config.json's where it has one, else CLIP's."""
    folder = check_clip_folder(folder)
    from transformers import CLIPModel

    try:
        from transformers import CLIPTokenizerFast as Tokenizer
    except ImportError:
        from transformers import CLIPTokenizer as Tokenizer
    model = CLIPModel.from_pretrained(str(folder), local_files_only=True).to(device).eval()
    tokenizer = Tokenizer.from_pretrained(str(folder), local_files_only=True)
    mean, std = CLIP_MEAN, CLIP_STD
    pre = folder / "preprocessor_config.json"
    if pre.is_file():
        cfg = json.loads(pre.read_text())
        mean, std = tuple(cfg.get("image_mean", mean)), tuple(cfg.get("image_std", std))
    return model, tokenizer, (mean, std)


def instance_crops(rgb: np.ndarray, masks: np.ndarray, ids: list[int], margin: float = 0.15) -> dict[int, np.ndarray]:
    """Each id's crop (uint8 [S,S,3]): the bounding box of its mask in the view where it has most pixels, grown
    by `margin` of its size on each side, pixels outside the mask CLIP's mean colour, padded square around it."""
    rgb, masks = np.asarray(rgb), np.asarray(masks)
    fill = np.round(np.array(CLIP_MEAN) * 255).astype(np.uint8)
    out = {}
    for i in ids:
        sel = masks == i
        view = int(np.argmax(sel.reshape(len(sel), -1).sum(1)))
        rows, cols = np.flatnonzero(sel[view].any(1)), np.flatnonzero(sel[view].any(0))
        if not len(rows):
            continue
        pad = int(np.ceil(margin * max(rows[-1] - rows[0] + 1, cols[-1] - cols[0] + 1)))
        r0, r1 = max(rows[0] - pad, 0), min(rows[-1] + pad + 1, sel.shape[1])
        c0, c1 = max(cols[0] - pad, 0), min(cols[-1] + pad + 1, sel.shape[2])
        crop = np.where(sel[view, r0:r1, c0:c1, None], rgb[view, r0:r1, c0:c1], fill)
        h, w = crop.shape[:2]
        side = max(h, w)
        square = np.broadcast_to(fill, (side, side, 3)).copy()
        square[(side - h) // 2 : (side - h) // 2 + h, (side - w) // 2 : (side - w) // 2 + w] = crop
        out[int(i)] = square
    return out


def pixel_values(crops: list[np.ndarray], size: int, mean=CLIP_MEAN, std=CLIP_STD):
    """[N,3,size,size] float tensor: square uint8 crops resized (bicubic, antialiased) and normalised as CLIP's."""
    import torch
    import torch.nn.functional as F

    out = []
    for crop in crops:
        x = torch.as_tensor(np.ascontiguousarray(crop), dtype=torch.float32).permute(2, 0, 1)[None] / 255.0
        x = F.interpolate(x, size=(size, size), mode="bicubic", antialias=True, align_corners=False).clamp(0, 1)
        out.append(x[0])
    x = torch.stack(out)
    return (x - torch.tensor(mean).view(1, 3, 1, 1)) / torch.tensor(std).view(1, 3, 1, 1)


@functools.lru_cache(maxsize=2)
def _cached(folder: str, device: str):
    return load_clip(folder, device)  # one load per worker process for all its episodes


class ClipScorer:
    """Cosine similarity of image crops to a phrase, in the embedding space of the CLIP in `folder`."""

    def __init__(self, folder: str | Path, device: str = "cpu") -> None:
        self.folder, self.device = Path(folder).resolve(), device
        self.model, self.tokenizer, (self.mean, self.std) = _cached(str(self.folder), device)
        self.size = int(self.model.config.vision_config.image_size)

    @property
    def logit_scale(self) -> float:
        return float(self.model.logit_scale.detach().exp().clamp(max=100.0))

    def embed_images(self, crops: list[np.ndarray]) -> np.ndarray:
        """[N,D] unit-length image embeddings."""
        import torch

        with torch.no_grad():
            out = self.model.get_image_features(pixel_values=pixel_values(crops, self.size, self.mean, self.std))
        return _unit(getattr(out, "pooler_output", out))  # transformers 5 returns the output, 4 the tensor

    def embed_text(self, text: str) -> np.ndarray:
        """[D] unit-length text embedding."""
        import torch

        most = int(self.model.config.text_config.max_position_embeddings)
        tokens = self.tokenizer([text], padding=True, truncation=True, max_length=most, return_tensors="pt")
        with torch.no_grad():
            out = self.model.get_text_features(input_ids=tokens["input_ids"], attention_mask=tokens["attention_mask"])
        return _unit(getattr(out, "pooler_output", out))[0]

    def similarities(self, text: str, crops: list[np.ndarray]) -> np.ndarray:
        """[N] cosine similarity of each crop to `text`."""
        if not crops:
            return np.zeros(0)
        return self.embed_images(crops) @ self.embed_text(text)


def _unit(x) -> np.ndarray:
    x = x.detach().cpu().double().numpy()
    return x / np.maximum(np.linalg.norm(x, axis=-1, keepdims=True), 1e-12)
