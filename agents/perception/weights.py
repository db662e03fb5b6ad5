"""Local model folders in the Hugging Face layout (SAM, CLIP): checked before anything loads, in one line each.

Nothing is downloaded: a model comes from a folder the user names, with `config.json` and its weights file.
"""

from __future__ import annotations

from pathlib import Path

WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")


def check_weights_folder(folder: str | Path, model: str, published_as: str, error: type[Exception]) -> Path:
    """`folder` as a Path when it holds `config.json` and a weights file; else `error` with one line naming the folder,
    what it lacks, and the layout (`published_as`, e.g. "facebook/sam-vit-*")."""
    folder = Path(folder)
    if not folder.is_dir():
        raise error(
            f"{model} weights folder {folder} does not exist (give a local folder with config.json and "
            f"{' or '.join(WEIGHT_FILES)}; nothing is downloaded)"
        )
    if not (folder / "config.json").is_file() or not any((folder / f).is_file() for f in WEIGHT_FILES):
        raise error(
            f"{model} weights folder {folder} lacks config.json or {' / '.join(WEIGHT_FILES)} "
            f"(the Hugging Face layout of {published_as})"
        )
    return folder
