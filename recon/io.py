"""A views folder on disk: what `dreamgrasp reconstruct` reads and `dreamgrasp capture` writes.

DIR/cameras.json   {"views": [{"name", "K" 3x3, "cam2world" 4x4, "width", "height"}], "workspace": {"lower", "upper"}}
DIR/labels.json    {"<mask id>": "<label>"}
DIR/<name>_rgb.png      8-bit RGB
DIR/<name>_mask.png     instance ids (8- or 16-bit grey, 0 = background)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from PIL import Image

from recon.views import ReconInputError


def write_views_folder(out: str | Path, rgb, masks, K, cam2world, labels: dict, workspace: dict) -> Path:
    """Save V views (rgb [V,H,W,3] uint8, masks [V,H,W], K [V,3,3], cam2world [V,4,4]) and their metadata."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cams = []
    for v in range(len(rgb)):
        name = f"view{v}"
        Image.fromarray(np.asarray(rgb[v], dtype=np.uint8)).save(out / f"{name}_rgb.png")
        Image.fromarray(np.asarray(masks[v]).astype(np.uint16)).save(out / f"{name}_mask.png")
        H, W = np.asarray(masks[v]).shape
        cams.append({"name": name, "K": np.asarray(K[v]).tolist(), "cam2world": np.asarray(cam2world[v]).tolist(),
                     "width": W, "height": H})  # fmt: skip
    ws = {k: np.asarray(v, dtype=float).tolist() for k, v in workspace.items()}
    (out / "cameras.json").write_text(json.dumps({"views": cams, "workspace": ws}, indent=1))
    (out / "labels.json").write_text(json.dumps({str(k): v for k, v in labels.items()}, indent=1))
    return out


def read_views_folder(folder: str | Path) -> tuple[dict, dict[int, str], dict]:
    """-> views dict (rgb, masks, K, cam2world as arrays), labels, workspace; errors name the missing piece."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ReconInputError(f"input folder {folder} does not exist")
    cams_path = folder / "cameras.json"
    if not cams_path.is_file():
        raise ReconInputError(f"{folder} has no cameras.json (see `recon.io` for the folder layout)")
    meta = json.loads(cams_path.read_text())
    if "views" not in meta or not meta["views"]:
        raise ReconInputError(f"{cams_path} lists no views")
    if "workspace" not in meta:
        raise ReconInputError(f"{cams_path} has no workspace box (lower, upper)")
    labels_path = folder / "labels.json"
    labels = {int(k): v for k, v in json.loads(labels_path.read_text()).items()} if labels_path.is_file() else {}
    rgb, masks, K, c2w = [], [], [], []
    for cam in meta["views"]:
        name = cam["name"]
        for suffix in ("rgb", "mask"):
            if not (folder / f"{name}_{suffix}.png").is_file():
                raise ReconInputError(f"{folder} lacks {name}_{suffix}.png named in cameras.json")
        rgb.append(np.asarray(Image.open(folder / f"{name}_rgb.png").convert("RGB")))
        masks.append(np.asarray(Image.open(folder / f"{name}_mask.png")).astype(np.int64))
        K.append(np.asarray(cam["K"], dtype=float))
        c2w.append(np.asarray(cam["cam2world"], dtype=float))
    shapes = {a.shape[:2] for a in rgb + masks}
    if len(shapes) != 1:
        raise ReconInputError(f"images and masks in {folder} differ in size: {sorted(shapes)}")
    views = {"rgb": np.stack(rgb), "masks": np.stack(masks), "K": np.stack(K), "cam2world": np.stack(c2w)}
    return views, labels, meta["workspace"]
