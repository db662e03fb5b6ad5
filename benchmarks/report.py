"""Where benchmark scripts put their results: a measure/value table printed and saved under runs/bench."""

from __future__ import annotations

from pathlib import Path

from agents.evaluation.run_folder import atomic_write, atomic_write_json, versions

BENCH_PACKAGES = ("numpy", "pybullet", "python-fcl", "torch")  # the libraries whose speed the benchmarks measure


def save_measures(name: str, rows: dict, settings: dict | None = None, out: Path = Path("runs/bench")) -> str:
    """Print `rows` as a Markdown table and write runs/bench/<name>.md and .json (with settings and versions)."""
    table = "\n".join(["| measure | value |", "|---|---|"] + [f"| {k} | {v} |" for k, v in rows.items()])
    print(table)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write(out / f"{name}.md", table + "\n")
    record = {"measures": rows, "settings": settings or {}, "versions": versions(BENCH_PACKAGES)}
    atomic_write_json(out / f"{name}.json", record)
    return table
