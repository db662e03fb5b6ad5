"""Diff two eval runs' episode rows in every column but the timings: the check that a redesign changed no outcome.

    python benchmarks/row_diff.py benchmarks/baselines/structure/oracle-declutter-2-dev-first10.csv \
        runs/s/declutter-2-dev/episodes.csv

Rows are matched by (objects, seed) and read through `results.read_rows`, so an old CSV is migrated to today's
columns first (the outcome columns from its reason text). An env id that is now out of date counts as its current
version (`DreamGrasp/ShelfDeclutter-v0` = `-v1`: the same scenes). Prints one line per differing cell, the rows
only one side has, and a count; `--timings` adds the timing columns. Exits 0 either way: a row that differs is for
a person to explain.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import dreamgrasp_env
from agents.evaluation.results import read_rows
from agents.evaluation.rows import ROW_FIELDS, TIMING_FIELDS


def _key(row: dict) -> tuple[int, int]:
    return int(row["objects"]), int(row["seed"])


def _cell(column: str, value: object) -> str:
    text = "" if value is None else str(value)
    return dreamgrasp_env.DEPRECATED_ENV_IDS.get(text, text) if column == "env" else text


def row_diff(before: list[dict], after: list[dict], timings: bool = False) -> list[str]:
    """Lines naming each (objects, seed, column) whose cells differ, and the rows one side lacks."""
    columns = [c for c in ROW_FIELDS if timings or c not in TIMING_FIELDS]
    old, new = {_key(r): r for r in before}, {_key(r): r for r in after}
    lines = [f"{k}: only before" for k in sorted(set(old) - set(new))]
    lines += [f"{k}: only after" for k in sorted(set(new) - set(old))]
    for k in sorted(set(old) & set(new)):
        for c in columns:
            a, b = _cell(c, old[k].get(c)), _cell(c, new[k].get(c))
            if a != b:
                lines.append(f"objects {k[0]} seed {k[1]} {c}: {a!r} before, {b!r} after")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("before", type=Path, help="episodes CSV of the run before")
    parser.add_argument("after", type=Path, help="episodes CSV of the run after")
    parser.add_argument("--timings", action="store_true", help="compare the timing columns too")
    args = parser.parse_args()
    before, after = read_rows(args.before), read_rows(args.after)
    lines = row_diff(before, after, args.timings)
    print("\n".join(lines) if lines else "no differences")
    print(f"{len(before)} rows before, {len(after)} after; {len(lines)} differences")


if __name__ == "__main__":
    main()
