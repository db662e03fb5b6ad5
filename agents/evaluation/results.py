"""Episode rows on disk: one CSV row per episode, appended as episodes finish, read back to resume."""

from __future__ import annotations

import csv
from pathlib import Path

from agents.evaluation.episode import ROW_FIELDS
from agents.evaluation.stats import failure_of


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def upgrade_header(path: Path) -> None:
    """Rewrite a CSV written with older columns under today's, so appended rows line up with the header."""
    if not path.exists():
        return
    with path.open() as f:
        header = next(csv.reader(f), None)
    if header is None or header == ROW_FIELDS:
        return
    rows = read_rows(path)
    for r in rows:
        if "failure" not in header and str(r.get("success")) not in ("True", "true", "1"):
            r["failure"] = failure_of(r)
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ROW_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows({k: r.get(k, "") for k in ROW_FIELDS} for r in rows)
    tmp.replace(path)
