"""Pictures of a reconstruction: input views, rendered views, instance masks, side by side."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from recon.render import render_instance_masks, render_model

PALETTE = np.array(
    [
        [230, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
        [250, 190, 212],
        [0, 128, 128],
        [170, 110, 40],
    ],
    dtype=np.uint8,
)


def colourise(ids: np.ndarray) -> np.ndarray:
    """Instance-id image [H,W] -> RGB uint8 (0 black)."""
    out = np.zeros((*ids.shape, 3), dtype=np.uint8)
    for i in np.unique(ids):
        if i > 0:
            out[ids == i] = PALETTE[(int(i) - 1) % len(PALETTE)]
    return out


@torch.no_grad()
def save_views_figure(recon, path: str | Path) -> None:
    """Rows per view: input RGB | rendered RGB | input masks | rendered instance masks (cropped to the objects)."""
    from PIL import Image

    v = recon.views
    W, H = v.size
    out = render_model(recon.model, v.viewmats, v.K, W, H, recon.config.backend, features=False)
    inst = render_instance_masks(recon.instances, v.K, v.viewmats, W, H, recon.config.backend)
    rows = []
    for j in range(v.count):
        rows.append(
            np.concatenate(
                [
                    (v.rgb[j].numpy() * 255).astype(np.uint8),
                    (out.rgb[j].clamp(0, 1).numpy() * 255).astype(np.uint8),
                    colourise(v.masks[j].numpy()),
                    colourise(inst[j].numpy()),
                ],
                axis=1,
            )
        )
    picture = np.concatenate(rows, axis=0)
    # Crop every panel to the objects (union of the masks, padded) and enlarge, so small objects show.
    union = (v.masks > 0).any(0).numpy()
    if union.any():
        ys, xs = np.nonzero(union)
        pad = max(4, int(0.15 * max(np.ptp(ys) + 1, np.ptp(xs) + 1)))
        y0, y1 = max(0, ys.min() - pad), min(H, ys.max() + pad + 1)
        x0, x1 = max(0, xs.min() - pad), min(W, xs.max() + pad + 1)
        panels = [picture[j * H + y0 : j * H + y1, p * W + x0 : p * W + x1] for j in range(v.count) for p in range(4)]
        grid = [np.concatenate(panels[4 * j : 4 * j + 4], axis=1) for j in range(v.count)]
        picture = np.concatenate(grid, axis=0)
    scale = max(1, 192 // max(1, picture.shape[0] // v.count))
    Image.fromarray(picture).resize((picture.shape[1] * scale, picture.shape[0] * scale), Image.NEAREST).save(path)
