"""Where benchmark scripts put their results: a measure/value table printed and saved under runs/bench."""

from __future__ import annotations

import json
import platform
import sys
from importlib import metadata
from pathlib import Path


def versions() -> dict[str, str]:
    """Python and the libraries whose speed the benchmarks measure."""
    out = {"python": sys.version.split()[0], "machine": platform.machine()}
    for name in ("numpy", "pybullet", "python-fcl", "torch"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            pass
    return out


def save_measures(name: str, rows: dict, settings: dict | None = None, out: Path = Path("runs/bench")) -> str:
    """Print `rows` as a Markdown table and write runs/bench/<name>.md and .json (with settings and versions)."""
    table = "\n".join(["| measure | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows.items()])
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{name}.md").write_text(table + "\n")
    record = {"measures": rows, "settings": settings or {}, "versions": versions()}
    (out / f"{name}.json").write_text(json.dumps(record, indent=2))
    return table
