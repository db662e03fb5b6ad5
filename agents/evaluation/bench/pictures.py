"""The recognition benchmark's pictures: ground-truth vs predicted depth from four views, the error, the masks."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agents.evaluation.rows import counted


def picture_stem(preset: str, split: str, objects: int, seed: int) -> str:
    """File name (no suffix) of a scene's pictures: the easy split keeps the names from before the splits."""
    return f"{preset}_{'' if split == 'easy' else split + '_'}{objects}obj_seed{seed}"


def save_scene_pictures(
    folder: Path, preset: str, objects: int, seed: int, cams, gt, sources, split: str = "easy"
) -> None:
    """Ground-truth vs predicted depth from four views with the error drawn, and the instance masks."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from recon.figures import colourise

    folder.mkdir(parents=True, exist_ok=True)
    # Elevation 20 degrees, four azimuths (with the default 4 x 20 cameras); spread over fewer cameras otherwise.
    picks = (
        [20 + k for k in (0, 5, 10, 15)]
        if len(cams) >= 40
        else sorted({int(k) for k in np.linspace(0, len(cams) - 1, min(4, len(cams)))})
    )
    n_src = len(sources)
    fig, axes = plt.subplots(len(picks), 2 + 3 * n_src, figsize=(2.0 * (2 + 3 * n_src), 2.0 * len(picks)))
    vmax = float(gt.depth[gt.depth > 0].max()) if (gt.depth > 0).any() else 2.0
    vmin = float(gt.depth[gt.depth > 0].min()) if (gt.depth > 0).any() else 1.0
    for r, v in enumerate(picks):
        cols = [("GT depth", gt.depth[v], "depth"), ("GT masks", colourise(gt.masks[v]), None)]
        for name, (p_scene, _, p_ids) in sources.items():
            err = np.where((gt.depth[v] > 0) | (p_scene[v] > 0), np.abs(p_scene[v] - gt.depth[v]), np.nan)
            cols += [
                (f"{name} depth", p_scene[v], "depth"),
                (f"{name} |error| m", err, "err"),
                (f"{name} masks", colourise(p_ids[v]), None),
            ]
        for c, (title, img, kind) in enumerate(cols):
            ax = axes[r, c]
            if kind == "depth":
                ax.imshow(np.where(img > 0, img, np.nan), vmin=vmin, vmax=vmax, cmap="viridis")
            elif kind == "err":
                ax.imshow(np.minimum(img, 0.2), vmin=0, vmax=0.2, cmap="magma")
            else:
                ax.imshow(img)
            ax.set_axis_off()
            if r == 0:
                ax.set_title(title, fontsize=7)
    title = f"{preset}, {split} split, {counted(objects, 'object')}, seed {seed} (error clipped at 0.2 m)"
    fig.suptitle(title, fontsize=8)
    fig.tight_layout()
    fig.savefig(folder / f"{picture_stem(preset, split, objects, seed)}.png", dpi=110)
    plt.close(fig)
