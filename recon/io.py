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

from recon.views import ReconInputError, Workspace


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
        cams.append(
            {
                "name": name,
                "K": np.asarray(K[v]).tolist(),
                "cam2world": np.asarray(cam2world[v]).tolist(),
                "width": W,
                "height": H,
            }
        )
    ws = {k: np.asarray(v, dtype=float).tolist() for k, v in workspace.items()}
    (out / "cameras.json").write_text(json.dumps({"views": cams, "workspace": ws}, indent=1))
    (out / "labels.json").write_text(json.dumps({str(k): v for k, v in labels.items()}, indent=1))
    return out


def read_views_folder(folder: str | Path) -> tuple[dict, dict[int, str], dict]:
    """-> views dict (rgb, masks, K, cam2world as arrays), labels, workspace.

    Every problem is a one-line `ReconInputError` naming the file and what is wrong with it: a missing
    or unreadable file, JSON that does not parse, a missing key, a K that is not 3x3 (or a cam2world
    not 4x4) of finite numbers, a mask with colour channels, an rgb and a mask of different sizes.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ReconInputError(f"input folder {folder} does not exist")
    cams_path = folder / "cameras.json"
    if not cams_path.is_file():
        raise ReconInputError(f"{folder} has no cameras.json (see `recon.io` for the folder layout)")
    meta = _read_json(cams_path)
    if not isinstance(meta, dict):
        raise ReconInputError(f"{cams_path}: expected an object with 'views' and 'workspace', got {_kind(meta)}")
    if "views" not in meta:
        raise ReconInputError(f"{cams_path}: missing key 'views'")
    if not isinstance(meta["views"], list) or not meta["views"]:
        raise ReconInputError(f"{cams_path}: 'views' must be a non-empty list of views, got {_kind(meta['views'])}")
    if "workspace" not in meta:
        raise ReconInputError(f"{cams_path}: missing key 'workspace' (a box with lower and upper)")
    try:
        Workspace.from_any(meta["workspace"])
    except (ReconInputError, ValueError, TypeError) as error:
        raise ReconInputError(f"{cams_path}: workspace: {_one_line(error)}") from None
    labels = _read_labels(folder / "labels.json")
    rgb, masks, K, c2w = [], [], [], []
    for i, cam in enumerate(meta["views"]):
        where = f"{cams_path}: views[{i}]"
        if not isinstance(cam, dict):
            raise ReconInputError(f"{where} must be an object, got {_kind(cam)}")
        missing = [key for key in ("name", "K", "cam2world") if key not in cam]
        if missing:
            raise ReconInputError(f"{where} is missing key(s) {missing}")
        name = cam["name"]
        if not isinstance(name, str) or not name or Path(name).name != name:
            raise ReconInputError(f"{where}: 'name' must be a file-name stem like 'view0', got {name!r}")
        where = f"{cams_path}: view {name!r}"
        K.append(_matrix(where, "K", cam["K"], (3, 3)))
        c2w.append(_matrix(where, "cam2world", cam["cam2world"], (4, 4)))
        rgb_path, mask_path = folder / f"{name}_rgb.png", folder / f"{name}_mask.png"
        image = _read_png(rgb_path, f"named by view {name!r} in cameras.json")
        mask_image = _read_png(mask_path, f"named by view {name!r} in cameras.json")
        bands = mask_image.getbands()
        if len(bands) != 1:
            raise ReconInputError(
                f"{mask_path}: a mask must be one channel of instance ids (8- or 16-bit grey), "
                f"got {len(bands)} channels (mode {mask_image.mode})"
            )
        rgb_image, mask = np.asarray(image.convert("RGB")), np.asarray(mask_image)
        if rgb_image.shape[:2] != mask.shape:
            (h, w), (mh, mw) = rgb_image.shape[:2], mask.shape
            raise ReconInputError(f"{mask_path} is {mw}x{mh} pixels but {rgb_path.name} is {w}x{h}")
        for key, size in (("width", rgb_image.shape[1]), ("height", rgb_image.shape[0])):
            if key in cam and cam[key] != size:
                raise ReconInputError(f"{where}: {key} {cam[key]!r} but {rgb_path.name} is {size} pixels")
        rgb.append(rgb_image)
        masks.append(mask.astype(np.int64))
    shapes = {a.shape[:2] for a in rgb + masks}
    if len(shapes) != 1:
        raise ReconInputError(f"images and masks in {folder} differ in size: {sorted(shapes)}")
    views = {"rgb": np.stack(rgb), "masks": np.stack(masks), "K": np.stack(K), "cam2world": np.stack(c2w)}
    return views, labels, meta["workspace"]


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split()) or type(error).__name__


def _kind(value) -> str:
    return f"{type(value).__name__} {json.dumps(value)[:60]}"


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ReconInputError(
            f"{path}: not valid JSON ({error.msg} at line {error.lineno} column {error.colno})"
        ) from None
    except (OSError, UnicodeDecodeError) as error:
        raise ReconInputError(f"{path}: cannot be read ({_one_line(error)})") from None


def _read_labels(path: Path) -> dict[int, str]:
    if not path.is_file():
        return {}
    raw = _read_json(path)
    if not isinstance(raw, dict):
        raise ReconInputError(f"{path}: expected an object {{mask id: label}}, got {_kind(raw)}")
    labels = {}
    for key, label in raw.items():
        if not key.strip().isdigit() or not isinstance(label, str):
            raise ReconInputError(f"{path}: entries map a mask id to a label string, got {key!r}: {label!r}")
        labels[int(key)] = label
    return labels


def _matrix(where: str, key: str, value, shape: tuple[int, int]) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ReconInputError(
            f"{where}: {key} must be a {shape[0]}x{shape[1]} matrix of numbers, "
            f"got a ragged or non-numeric {_kind(value)}"
        ) from None
    if a.shape != shape:
        raise ReconInputError(f"{where}: {key} must be {shape[0]}x{shape[1]}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ReconInputError(f"{where}: {key} contains NaN or inf")
    return a


def _read_png(path: Path, named_by: str) -> Image.Image:
    """The decoded image (decoded now, so a truncated file fails here and not later)."""
    if not path.is_file():
        raise ReconInputError(f"{path}: missing ({named_by})")
    try:
        with Image.open(path) as image:
            image.load()
            return image.copy()
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as error:
        # PIL: UnidentifiedImageError (an OSError) for a broken header, OSError "truncated" for cut data
        raise ReconInputError(f"{path}: not a readable image ({_one_line(error)})") from None
