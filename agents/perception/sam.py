"""Segment Anything from a local weights folder, prompted from the known shelf's foreground.

`SamSegmenter(folder)` loads SAM in the Hugging Face layout (`config.json` + `model.safetensors` or
`pytorch_model.bin`, as `facebook/sam-vit-base` is published; `transformers.SamModel`, the `[sam]` extra).
Nothing is downloaded: a missing folder or missing files is a one-line error naming the folder.

Automatic mask generation, prompted from the foreground: the default segmenter's empty-shelf foreground
(`ShelfSegmenter.foreground`) is sampled on a grid of points; each point prompts SAM for three masks,
the best by predicted IoU is kept when it passes `pred_iou_threshold` and `stability_threshold` (the
IoU of the mask thresholded at logit +1 and -1), overlapping masks are suppressed (NMS on mask IoU, best
first), and the survivors paint the foreground, smallest first where they overlap. Foreground pixels no
mask took join the nearest painted instance in their connected component, or form an instance of their
own when their component got no mask.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy import ndimage

from agents.perception.segmentation import ShelfSegmenter, _relabel, check_inputs
from agents.perception.weights import check_weights_folder


class SamWeightsError(FileNotFoundError):
    """The SAM weights folder is missing or incomplete; the message names it."""


@dataclass
class SamConfig:
    """Prompting and filtering of SAM's masks."""

    point_stride: int = 8  # one prompt per stride x stride pixels of foreground
    max_points: int = 256  # per view (the grid's stride grows until it fits)
    batch: int = 64  # prompts per forward pass
    pred_iou_threshold: float = 0.80
    stability_threshold: float = 0.85
    nms_iou: float = 0.7
    min_pixels: int = 12
    device: str = "cpu"


def load_sam(folder: str | Path, device: str = "cpu"):
    """(SamModel, SamImageProcessor) from a local folder in the Hugging Face layout; one-line errors otherwise."""
    folder = check_weights_folder(folder, "SAM", "facebook/sam-vit-*", SamWeightsError)
    try:
        from transformers import SamModel

        try:  # the PIL image processor needs no torchvision (whose wheels here need a CUDA torch)
            from transformers import SamImageProcessorPil as SamImageProcessor
        except ImportError:
            from transformers import SamImageProcessor
    except ImportError as err:
        raise ImportError(f"the SAM segmenter needs transformers: pip install 'dreamgrasp[sam]' ({err})") from None
    model = SamModel.from_pretrained(str(folder), local_files_only=True).to(device).eval()
    size = int(model.config.vision_config.image_size)
    if (folder / "preprocessor_config.json").is_file():
        processor = SamImageProcessor.from_pretrained(str(folder), local_files_only=True)
    else:
        processor = SamImageProcessor(size={"longest_edge": size}, pad_size={"height": size, "width": size})
    return model, processor


def _mask_nms(masks: np.ndarray, scores: np.ndarray, iou: float) -> list[int]:
    """Indices of masks kept by greedy NMS on mask IoU, best score first."""
    order = np.argsort(-scores)
    flat = masks.reshape(len(masks), -1).astype(np.float32)
    areas = flat.sum(1)
    inter = flat @ flat.T
    union = areas[:, None] + areas[None, :] - inter
    ious = inter / np.maximum(union, 1)
    keep: list[int] = []
    for i in order:
        if all(ious[i, j] <= iou for j in keep):
            keep.append(int(i))
    return keep


class SamSegmenter:
    """SAM prompted from the shelf foreground (module docstring); a `Segmenter`."""

    name = "sam"

    def __init__(self, folder: str | Path, config: SamConfig | None = None, foreground: ShelfSegmenter | None = None):
        self.config = config or SamConfig()
        self.folder = Path(folder)
        self.model, self.processor = load_sam(self.folder, self.config.device)
        self.background = foreground or ShelfSegmenter()

    def prompts(self, fg: np.ndarray) -> np.ndarray:
        """[P,2] (x, y) pixel prompts on a grid over the foreground."""
        stride = self.config.point_stride
        while True:
            vv, uu = np.mgrid[stride // 2 : fg.shape[0] : stride, stride // 2 : fg.shape[1] : stride]
            on = fg[vv, uu]
            if on.sum() <= self.config.max_points:
                return np.stack([uu[on], vv[on]], -1).astype(np.float32)
            stride += 2

    def masks(self, image: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """SAM's best mask per point prompt: (masks [P,H,W] bool, scores [P])."""
        import torch

        if len(points) == 0:
            return np.zeros((0, *image.shape[:2]), bool), np.zeros(0)
        inputs = self.processor(images=image, return_tensors="pt")
        dev = self.config.device
        scale = inputs["reshaped_input_sizes"][0].float() / inputs["original_sizes"][0].float()  # (h, w)
        out_masks, out_scores = [], []
        with torch.no_grad():
            embeddings = self.model.get_image_embeddings(inputs["pixel_values"].to(dev))
            for start in range(0, len(points), self.config.batch):
                pts = torch.as_tensor(points[start : start + self.config.batch]) * scale.flip(0)
                out = self.model(
                    image_embeddings=embeddings, input_points=pts[None, :, None, :].to(dev), multimask_output=True
                )
                logits = self.processor.post_process_masks(
                    out.pred_masks.cpu(), inputs["original_sizes"], inputs["reshaped_input_sizes"], binarize=False
                )[0]
                iou = out.iou_scores[0].cpu()  # [P, 3]
                best = iou.argmax(-1)
                chosen = logits[torch.arange(len(best)), best]  # [P,H,W]
                hi, lo = (chosen > 1.0).flatten(1).sum(1), (chosen > -1.0).flatten(1).sum(1)
                stability = hi.float() / lo.clamp(min=1).float()
                score = iou.max(-1).values
                ok = (score >= self.config.pred_iou_threshold) & (stability >= self.config.stability_threshold)
                out_masks.append((chosen > 0)[ok].numpy())
                out_scores.append(score[ok].numpy())
        return np.concatenate(out_masks), np.concatenate(out_scores)

    def segment(self, rgb, K, cam2world, shelf: dict) -> np.ndarray:
        rgb, K, cam2world = check_inputs(rgb, K, cam2world)
        fg = self.background.foreground(rgb, K, cam2world, shelf)
        out = []
        for v in range(len(rgb)):
            masks, scores = self.masks(rgb[v], self.prompts(fg[v]))
            masks &= fg[v][None]
            big = masks.reshape(len(masks), -1).sum(1) >= self.config.min_pixels
            masks, scores = masks[big], scores[big]
            labels = np.zeros(fg[v].shape, np.int32)
            kept = _mask_nms(masks, scores, self.config.nms_iou) if len(masks) else []
            for k, i in enumerate(sorted(kept, key=lambda i: -masks[i].sum())):  # smaller masks paint last, on top
                labels[masks[i]] = k + 1
            out.append(_relabel(_fill_foreground(labels, fg[v])))
        return np.stack(out).astype(np.int32)


def _fill_foreground(labels: np.ndarray, fg: np.ndarray) -> np.ndarray:
    """Foreground pixels no mask took: the nearest painted instance in their component, or a new instance."""
    comps, n = ndimage.label(fg, structure=np.ones((3, 3)))
    labels = labels.copy()
    next_id = int(labels.max()) + 1
    for c in range(1, n + 1):
        sel = comps == c
        todo = sel & (labels == 0)
        if not todo.any():
            continue
        painted = sel & (labels > 0)
        if not painted.any():
            labels[sel] = next_id
            next_id += 1
            continue
        _, (ii, jj) = ndimage.distance_transform_edt(~painted, return_indices=True)
        labels[todo] = labels[ii[todo], jj[todo]]
    return labels
