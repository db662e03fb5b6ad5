"""recon's one way to write a file whole: a temporary file beside it, flushed to disk, then renamed over it.

A reader sees the old file or the new one, never half of one, and a write that fails midway leaves the old file
as it was. recon imports neither of the other packages, so it keeps this helper itself; `agents` has its own in
`agents.evaluation.run_folder` (run folders), `dreamgrasp_env` one for its caches (`objects.collision`).
"""

from __future__ import annotations

import os
from pathlib import Path


def atomic_write(path: str | Path, data: bytes | str) -> Path:
    """Write `data` (text as UTF-8) to `path` atomically; returns the path."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with tmp.open("wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
