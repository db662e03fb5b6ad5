"""Episode rows on disk: one CSV row per episode, appended whole as episodes finish, read back to resume.

A crash can leave a torn last line; reading drops it (with a warning) and rewrites the file
atomically, so the episode simply runs again. `RunLock` keeps a second run out of a folder.
"""

from __future__ import annotations

import csv
import io
import logging
import os
from pathlib import Path

from agents.evaluation.episode import ROW_FIELDS
from agents.evaluation.stats import failure_of, is_success

log = logging.getLogger(__name__)
INT_FIELDS = ("objects", "seed", "steps", "collisions", "decisions")
FLOAT_FIELDS = ("planning_s", "mean_plan_s", "execution_s", "sim_s")


def _row_ok(row: dict) -> bool:
    """A complete, parsable row (a torn one has missing fields or a cut number)."""
    try:
        if any(row.get(k) is None for k in ROW_FIELDS if k != "failure"):
            return False
        for k in INT_FIELDS:
            int(row[k])
        for k in FLOAT_FIELDS:
            float(row[k])
        return str(row["success"]) in ("True", "False", "true", "false", "1", "0")
    except (KeyError, TypeError, ValueError):
        return False


def read_rows(path: Path) -> list[dict]:
    """The complete rows of an episodes CSV; a torn or unparsable row is left out."""
    if not path.exists():
        return []
    with path.open(newline="") as f:
        return [r for r in csv.DictReader(f) if _row_ok(r)]


def write_rows_atomically(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=ROW_FIELDS, extrasaction="ignore")
        w.writeheader()
        w.writerows({k: r.get(k, "") for k in ROW_FIELDS} for r in rows)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def repair(path: Path) -> list[dict]:
    """Bring an episodes CSV to today's header with only complete rows (dropping a torn last line with a
    warning); returns the rows. A file that needs no change is not rewritten."""
    if not path.exists():
        return []
    text = path.read_text()
    lines = text.splitlines()
    header = next(csv.reader(lines[:1]), None) if lines else None
    rows = list(csv.DictReader(io.StringIO(text)))
    good = [r for r in rows if _row_ok(r)]
    torn = not text.endswith("\n") and bool(lines)
    if len(good) != len(rows) or torn:
        log.warning("%s: dropped %d torn or unparsable row(s); those episodes run again", path, len(rows) - len(good))
    if header == ROW_FIELDS and len(good) == len(rows) and not torn:
        return good
    for r in good:
        r["failure"] = "" if is_success(r) else (r.get("failure") or failure_of(r))
    write_rows_atomically(path, good)
    return good


class RowWriter:
    """Appends one whole CSV line per row and flushes it to disk, so a crash tears at most the line in flight."""

    def __init__(self, path: Path) -> None:
        new = not path.exists() or path.stat().st_size == 0
        self.f = path.open("a", newline="")
        if new:
            self._write(dict(zip(ROW_FIELDS, ROW_FIELDS, strict=True)))

    def _write(self, row: dict) -> None:
        buf = io.StringIO()
        csv.DictWriter(buf, fieldnames=ROW_FIELDS, extrasaction="ignore").writerow(row)
        self.f.write(buf.getvalue())
        self.f.flush()
        os.fsync(self.f.fileno())

    def write(self, row: dict) -> None:
        self._write({k: row.get(k, "") for k in ROW_FIELDS})

    def close(self) -> None:
        self.f.close()

    def __enter__(self) -> RowWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class RunFolderBusy(RuntimeError):
    """Another process holds the run folder."""


class RunLock:
    """An exclusive lock on a run folder (`.lock`, holding the owner's PID) for as long as a run writes it.

    The operating system drops the lock when the process dies, so a killed run never blocks its resume.
    """

    def __init__(self, folder: Path) -> None:
        self.path = folder / ".lock"
        self.fd: int | None = None

    def __enter__(self) -> RunLock:
        import fcntl

        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 64).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise RunFolderBusy(f"{self.path.parent} is in use by another run (PID {owner}); wait for it or use "
                                "another --out") from None  # fmt: skip
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self.fd = fd
        return self

    def __exit__(self, *exc) -> None:
        import fcntl

        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None
