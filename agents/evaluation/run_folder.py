"""A run folder (`eval`, `recon-bench`): one run's config, its rows file, its lock, and the one way files are written.

`RunFolder` owns what both run kinds did each on their own:

- the lock (`RunLock`): a second writer stops with one line (`RunFolderBusy`) before it writes or deletes anything;
- the identity check: `config.json` of the run already in the folder is compared key by key with this run's
  identity, and a difference is refused (`RunFolderError`, naming the keys) unless --overwrite;
- append and resume: rows are appended whole (one write, flushed to disk, a stop deferred until it is done) and
  keyed (an episode's (objects, seed), a scene's (preset, split, objects, seed)); a rerun skips the keys done;
- repair: every row is validated on resume; a torn last line (a killed run's row in flight) or an invalid row is
  dropped with a logged warning, and the file is rewritten whole, so that row's episode or scene runs again;
- `atomic_write` / `atomic_write_json`: a temporary file beside the target, flushed, then renamed over it, so a
  reader sees the old file or the new one and a write that fails midway leaves the old file as it was;
- `versions()`: the Python, library versions and source commit recorded in config.json.

What a row holds is the caller's (`RowFormat`): `results.EPISODES` for eval, `bench.rows.SCENES` for recon-bench.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import platform
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import IO

log = logging.getLogger(__name__)
CONFIG = "config.json"
OVERWRITE_HINT = "use --overwrite or another --out"
VERSION_PACKAGES = (
    "dreamgrasp",
    "gymnasium",
    "pybullet",
    "numpy",
    "scipy",
    "trimesh",
    "coacd",
    "python-fcl",
    "ruckig",
    "torch",
)


# ---------------------------------------------------------------------------- atomic writes
@contextmanager
def _replacing(path: Path, mode: str) -> Iterator[IO]:
    """A temporary file beside `path`; when the block ends without an error it is flushed to disk and renamed over
    `path`, otherwise removed (`path` stays as it was). The one place in agents/ that renames files into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open(mode, **({} if "b" in mode else {"newline": ""})) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: Path, data: bytes | str) -> Path:
    """Write `data` (text as UTF-8) to `path` atomically."""
    with _replacing(path, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
    return Path(path)


def atomic_write_json(path: Path, obj: object, indent: int | None = 2, **dump_kw) -> Path:
    """`obj` as JSON at `path`, atomically: serialised into the temporary file, so an object that fails to serialise
    halfway leaves the old file."""
    with _replacing(path, "w") as f:
        json.dump(obj, f, indent=indent, **dump_kw)
    return Path(path)


# ---------------------------------------------------------------------------- what made the numbers
def source_commit() -> str:
    """The git commit of the checkout this code runs from ("-dirty" with uncommitted changes to tracked files),
    or "unknown" for an installed wheel or without git: which code made a run's numbers."""
    import subprocess

    root = Path(__file__).resolve().parents[2]
    if not (root / "pyproject.toml").is_file() or not (root / ".git").exists():
        return "unknown"
    try:
        rev = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, timeout=10
        )
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if rev.returncode != 0 or not rev.stdout.strip():
        return "unknown"
    return rev.stdout.strip() + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")


def versions(packages: Iterable[str] = VERSION_PACKAGES) -> dict[str, str]:
    """Python, the machine, the source commit and each package's version ("missing" when not installed)."""
    import importlib.metadata as md

    out = {"python": platform.python_version(), "machine": platform.machine(), "commit": source_commit()}
    for pkg in packages:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


# ---------------------------------------------------------------------------- the lock
class RunFolderBusy(RuntimeError):
    """Another process holds the run folder."""


class RunFolderError(ValueError):
    """The run folder holds another run's results."""


class RunLock:
    """An exclusive lock on a run folder (`.lock`, holding the owner's PID) for as long as a run writes it.

    The operating system drops the lock when the process dies, so a killed run never blocks its resume.
    """

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / ".lock"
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
            raise RunFolderBusy(
                f"{self.path.parent} is in use by another run (PID {owner}); wait for it or use another --out"
            ) from None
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


# ---------------------------------------------------------------------------- identity
def differing_keys(old: dict, new: dict, keys: Iterable[str] | None = None) -> list[str]:
    """The keys (all of both dicts', or `keys`) whose values differ, sorted when no `keys` are given."""
    keys = sorted(set(old) | set(new)) if keys is None else list(keys)
    return [k for k in keys if old.get(k) != new.get(k)]


def _differences(old: object, new: object, key: str) -> list[str]:
    """`key old here, new now`, per dotted leaf where both are dicts (a recon config: `recon.coarse.iterations`)."""
    if isinstance(old, dict) and isinstance(new, dict):
        return [d for k in differing_keys(old, new) for d in _differences(old.get(k), new.get(k), f"{key}.{k}")]
    return [f"{key} {_short(old)} here, {_short(new)} now"]


def _short(value: object, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _plain(value: object) -> object:
    """`value` as it reads back from JSON (tuples as lists), so a recorded identity compares equal to today's."""
    return json.loads(json.dumps(value))


# ---------------------------------------------------------------------------- rows
def _same(row: dict) -> dict:
    return row


@dataclass(frozen=True)
class RowFormat:
    """How a run folder's rows file reads: its name and columns, a row's key, which rows are whole (`valid`, on the
    row as read), how an older row gets today's columns (`upgrade`), and which older headers are migrated (None:
    any, the rows' validity decides)."""

    name: str
    fields: list[str]
    key: Callable[[dict], tuple]
    valid: Callable[[dict], bool]
    upgrade: Callable[[dict], dict] = _same
    old_headers: tuple[tuple[str, ...], ...] | None = None
    what: str = "row"  # "episode", "scene": the unit the messages count

    def header_ok(self, header: list[str] | None) -> bool:
        return header is None or header == self.fields or self.old_headers is None or tuple(header) in self.old_headers

    def read(self, path: Path) -> list[dict]:
        """The valid rows of `path` with today's columns; the file is not changed."""
        if not path.exists():
            return []
        with path.open(newline="") as f:
            return [self.upgrade(r) for r in csv.DictReader(f) if self.valid(r)]

    def lines(self, rows: Iterable[dict], header: bool = False) -> str:
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=self.fields, extrasaction="ignore")
        if header:
            w.writeheader()
        w.writerows({k: r.get(k, "") for k in self.fields} for r in rows)
        return buf.getvalue()

    def append(self, path: Path, rows: list[dict]) -> None:
        """`rows` appended in one write (the header first into a new file) and flushed to disk: a crash tears at
        most the last line."""
        new = not path.exists() or path.stat().st_size == 0
        with path.open("a", newline="") as f:
            f.write(self.lines(rows, header=new))
            f.flush()
            os.fsync(f.fileno())

    def repair(self, path: Path) -> list[dict]:
        """Bring `path` to today's header with only whole, valid rows; returns them. A torn last line (no newline
        at the end: the row a killed run was writing) and every invalid row are dropped with a warning, and their
        episodes or scenes run again. A file that needs no change is not rewritten."""
        if not path.exists():
            return []
        with path.open(newline="") as f:  # as written: a quoted cell's line break stays as it is
            text = f.read()
        header = next(csv.reader(io.StringIO(text)), None)
        rows = list(csv.DictReader(io.StringIO(text)))
        torn = bool(text) and not text.endswith("\n")
        if torn and rows:
            rows.pop()  # the row in flight, however much of it was written
        good = [r for r in rows if self.valid(r)]
        if torn or len(good) != len(rows):
            log.warning(
                "%s: dropped %s and %d invalid row(s); those %ss run again",
                path,
                "a torn last line" if torn else "no torn line",
                len(rows) - len(good),
                self.what,
            )
        if header == self.fields and len(good) == len(rows) and not torn:
            return good
        good = [self.upgrade(r) for r in good]
        atomic_write(path, self.lines(good, header=True))
        return good


# ---------------------------------------------------------------------------- the folder
class RunFolder:
    """One run's folder: `config.json` (identity, settings, versions), the rows file of `rows`, the lock.

    `identity` is what must match for a rerun to resume (compared key by key with what `recorded` reads from the
    config.json already there; by default its same keys, a missing one read as `defaults` gives it). Use it as
    `with RunFolder(...) as run:` - the identity is checked before anything is written, then the lock is taken, and
    with `overwrite` the old rows are deleted (only once the lock is held).
    """

    def __init__(
        self,
        path: Path,
        identity: dict,
        rows: RowFormat,
        *,
        overwrite: bool = False,
        defaults: dict | None = None,
        recorded: Callable[[dict], dict] | None = None,
        explain: Callable[[str, object, object], str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.identity = _plain(identity)
        self.format = rows
        self.overwrite = overwrite
        self.defaults = defaults or {}
        self._recorded = recorded
        self._explain = explain  # (key, value here, value now) -> words appended to that key's difference
        self.lock = RunLock(self.path)
        self.done: set[tuple] = set()

    @property
    def config_path(self) -> Path:
        return self.path / CONFIG

    @property
    def rows_path(self) -> Path:
        return self.path / self.format.name

    def recorded(self, old: dict) -> dict:
        """The identity of the run whose config.json is `old`."""
        if self._recorded is not None:
            return _plain(self._recorded(old))
        return {k: old.get(k, self.defaults.get(k)) for k in self.identity}

    def check(self) -> None:
        """Raise RunFolderError when the folder holds another run (its identity differs, naming the keys, or its
        config.json or rows file is not one this run can resume) - unless `overwrite`. Writes nothing."""
        if self.overwrite:
            return
        if self.config_path.exists():
            try:
                old = json.loads(self.config_path.read_text())
            except json.JSONDecodeError:
                raise RunFolderError(f"{self.config_path} is not JSON; {OVERWRITE_HINT}") from None
            was = self.recorded(old if isinstance(old, dict) else {})
            keys = list(self.identity) + [k for k in was if k not in self.identity]
            differ = differing_keys(was, self.identity, keys)
            if differ:
                said = [self._said(k, was.get(k), self.identity.get(k)) for k in differ]
                said = [d for per_key in said for d in per_key]
                said = said[:3] + ([f"{len(said) - 3} more"] if len(said) > 3 else [])
                raise RunFolderError(f"{self.path} holds results of another run ({'; '.join(said)}); {OVERWRITE_HINT}")
        if self.rows_path.exists():
            with self.rows_path.open(newline="") as f:
                first = f.readline()
            header = next(csv.reader([first]), None) if first.endswith("\n") else None  # None: a torn first write
            if not self.format.header_ok(header):
                raise RunFolderError(f"{self.rows_path} has other columns (an older run); {OVERWRITE_HINT}")

    def _said(self, key: str, was: object, now: object) -> list[str]:
        said = _differences(was, now, key)
        if self._explain is not None:
            said[0] += self._explain(key, was, now)
        return said

    def __enter__(self) -> RunFolder:
        self.check()
        self.lock.__enter__()  # a second run into this folder stops here, before it writes or deletes anything
        try:
            if self.overwrite:
                self.rows_path.unlink(missing_ok=True)
        except BaseException:
            self.lock.__exit__()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.lock.__exit__(*exc)

    def write_config(self, record: dict, indent: int = 2) -> dict:
        """config.json: `record` with the versions and the source commit; returns what was written."""
        record = record | {"versions": versions()}
        atomic_write_json(self.config_path, record, indent=indent)
        return record

    def resume(self) -> list[dict]:
        """The rows already done (the file repaired first); their keys are skipped by `todo`."""
        rows = self.format.repair(self.rows_path)
        self.done = {self.format.key(r) for r in rows}
        return rows

    def todo(self, keys: Iterable[tuple]) -> list[tuple]:
        """`keys` without the ones done (as read by `resume`), in their order."""
        return [k for k in keys if k not in self.done]

    def append(self, rows: list[dict]) -> None:
        """`rows` (an episode's, a scene's) appended whole: a stop asked for meanwhile waits until they are on disk."""
        from agents import interrupt

        with interrupt.deferred():
            self.format.append(self.rows_path, rows)
        self.done |= {self.format.key(r) for r in rows}

    def rows(self) -> list[dict]:
        """The valid rows on disk, with today's columns."""
        return self.format.read(self.rows_path)

    def progress(self, wanted: Iterable[tuple]) -> str:
        """How far the run got, for a stopped run's one line."""
        wanted = set(wanted)
        got = {self.format.key(r) for r in self.rows()} & wanted
        return f"{len(got)} of {len(wanted)} {self.format.what}s done; run the same command to resume"
