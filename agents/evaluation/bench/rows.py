"""The recognition benchmark's rows: one per scene and prediction source in `scenes.csv` (`SCENES`, the run
folder's `RowFormat`), keyed by (preset, split, objects, seed).

A row's `status` says whether the scene was scored ("ok") or failed ("failed", `error` saying why; no source). Rows
written before the column marked a failed scene with the source "-": they are migrated on read (`upgraded`).
"""

from __future__ import annotations

from pathlib import Path

from agents.evaluation.bench.scoring import ABS_KEYS, METRIC_KEYS, SURFACE_KEYS
from agents.evaluation.run_folder import RowFormat

OK, FAILED = "ok", "failed"
ROW_FIELDS = [
    "preset",
    "source",
    "split",
    "objects",
    "seed",
    *METRIC_KEYS,
    *ABS_KEYS,
    *SURFACE_KEYS,
    "instances",
    "lost",
    "recon_s",
    "scene_s",
    "status",
    "error",
]
OLD_FIELDS = tuple(k for k in ROW_FIELDS if k != "status")  # the columns before `status`
NUMBER_FIELDS = (*METRIC_KEYS, *ABS_KEYS, *SURFACE_KEYS, "instances", "lost", "recon_s", "scene_s")


def split_of(row: dict) -> str:
    """A row's scene split (rows from before the splits are easy scenes)."""
    return row.get("split") or "easy"


def scene_key(row: dict) -> tuple:
    return (row["preset"], split_of(row), int(row["objects"]), int(row["seed"]))


def upgraded(row: dict) -> dict:
    """`row` with a `status` (an older row's from its source: "-" or none was a failed scene)."""
    if row.get("status") in (OK, FAILED):
        return row
    failed = row.get("source") in ("-", None, "")
    return {**row, "status": FAILED if failed else OK, "source": "" if failed else row["source"]}


def is_failed(row: dict) -> bool:
    """A scene that failed (no prediction scored); the row has today's columns (`upgraded`)."""
    return row["status"] == FAILED


def _row_ok(row: dict) -> bool:
    """A whole row: every column of its file's header there and no extra cell, a preset, integer objects and
    seed, a known status (or none: an older row), and numbers (or empty cells) in the number columns."""
    try:
        if None in row or None in row.values() or not row.get("preset"):
            return False
        int(row["objects"])
        int(row["seed"])
        for k in NUMBER_FIELDS:
            if row.get(k):
                float(row[k])
        return row.get("status") in (OK, FAILED, "", None)
    except (KeyError, TypeError, ValueError):
        return False


SCENES = RowFormat(
    name="scenes.csv",
    fields=ROW_FIELDS,
    key=scene_key,
    valid=_row_ok,
    upgrade=upgraded,
    old_headers=(OLD_FIELDS,),
    what="scene",
)


def read_rows(path: Path) -> list[dict]:
    """The whole rows of a scenes.csv, with today's columns (the file is not changed)."""
    return SCENES.read(path)


def write_rows(path: Path, rows: list[dict]) -> None:
    """`rows` appended to a scenes.csv (the header first into a new file)."""
    SCENES.append(Path(path), rows)
