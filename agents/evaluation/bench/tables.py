"""The recognition benchmark's tables: means over scenes in the paper's Table 1 layout and the tight metrics
(`summarize`, a failed scene counting as 0), the pictures' links, and runs side by side (`compare_runs`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agents.evaluation.bench.rows import is_failed, read_rows, split_of, upgraded
from agents.evaluation.bench.scoring import ABS_KEYS, METRIC_KEYS, SURFACE_KEYS
from recon.metrics import CHAMFER_CAP_M

PAPER_ROWS = {  # Table 1 of the paper: scene d0.05/0.10/0.20, instance d0.05/0.10/0.20, mask IoU
    "CGC (paper)": (0.527, 0.575, 0.586, 0.467, 0.493, 0.495, 0.482),
    "Zero123* (paper)": (0.747, 0.789, 0.793, 0.666, 0.694, 0.695, 0.705),
    "DreamGrasp (paper)": (0.780, 0.827, 0.831, 0.749, 0.780, 0.781, 0.759),
}


def scored_rows(rows: list[dict]) -> list[dict]:
    """The rows the means are taken over: each failed scene stands in as a row per source that scores 0 (F, depth
    accuracy, IoU) and the capped Chamfer distance, so a failure lowers the means instead of leaving them."""
    rows = [upgraded(r) for r in rows]
    ok = [r for r in rows if not is_failed(r)]
    sources: dict[str, set[str]] = {}
    have: set[tuple] = set()
    for r in ok:
        sources.setdefault(r["preset"], set()).add(r["source"])
        have.add((r["preset"], r["source"], split_of(r), int(r["objects"]), int(r["seed"])))
    zeros = dict.fromkeys(METRIC_KEYS + ABS_KEYS + SURFACE_KEYS[1:], 0.0) | {"chamfer_mm": 1e3 * CHAMFER_CAP_M}
    out = list(ok)
    for r in rows:
        if not is_failed(r):
            continue
        for src in sorted(sources.get(r["preset"], {"mesh"})):
            if (r["preset"], src, split_of(r), int(r["objects"]), int(r["seed"])) not in have:
                out.append({**r, **zeros, "source": src, "failed": True})
    return out


def _mean(rs: list[dict], key: str) -> float:
    vals = [float(r[key]) for r in rs if r.get(key) not in (None, "")]
    return float(np.nanmean(vals)) if vals else float("nan")


def _cells(values: list[float], spec: str = ".3f") -> str:
    return " | ".join(format(v, spec) for v in values)


def summarize(rows: list[dict]) -> tuple[str, dict]:
    """Table 1 layout (means over scenes), the tight metrics and the per-object-count tables, as Markdown and a dict.

    A failed scene counts as 0 in every mean (see scored_rows); `failed` says how many there were.
    """
    rows = [upgraded(r) for r in rows]
    groups: dict[tuple, list[dict]] = {}
    several = len({split_of(r) for r in rows}) > 1  # then a method's row per split: "preset [hard]"
    for r in scored_rows(rows):
        name = f"{r['preset']} [{split_of(r)}]" if several else r["preset"]
        groups.setdefault((name, r["source"]), []).append(r)
    groups = dict(sorted(groups.items()))
    table: dict[str, dict] = {}
    lines = _paper_table(groups, table) + _tight_table(groups, table) + _wide_table(groups, table)
    lines += _per_count_table(groups)
    failed = [r for r in rows if is_failed(r)]
    if failed:
        lines += [
            "",
            f"{len(failed)} scene(s) failed (counted as 0): "
            + "; ".join(f"{split_of(r)} {r['objects']}/{r['seed']}: {r['error']}" for r in failed[:5]),
        ]
    return "\n".join(lines), table


def _paper_table(groups: dict[tuple, list[dict]], table: dict) -> list[str]:
    """The paper's Table 1 columns (relative depth accuracy, mask IoU), with the paper's rows below; fills `table`."""
    head = "| method | source | scenes | failed | scene d0.05 | d0.10 | d0.20 | inst d0.05 | d0.10 | d0.20 | mask IoU |"
    lines = [
        "Depth accuracy (relative threshold |d - d_gt| / d_gt < delta), mask IoU; means over scenes "
        "(a failed scene counts as 0).",
        "",
        head,
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (preset, source), rs in groups.items():
        means = [_mean(rs, k) for k in METRIC_KEYS]
        failed = sum(bool(r.get("failed")) for r in rs)
        table[f"{preset}/{source}"] = dict(zip(METRIC_KEYS, means, strict=True)) | {"scenes": len(rs), "failed": failed}
        lines.append(f"| {preset} | {source} | {len(rs)} | {failed} | {_cells(means)} |")
    for name, vals in PAPER_ROWS.items():
        lines.append(f"| {name} | - | 80 | - | {_cells(vals)} |")
    return lines


def _tight_table(groups: dict[tuple, list[dict]], table: dict) -> list[str]:
    """Chamfer-L1, F-scores and the tight absolute depth accuracies."""
    cap_mm = 1e3 * CHAMFER_CAP_M
    lines = [
        "",
        "Tight metrics: per true instance Chamfer-L1 (mm) and F-score at 1 / 2 cm between surface samples of "
        f"the predicted and true meshes (unmatched or lost: F 0, {cap_mm:.0f} mm), and absolute depth accuracy "
        "(|d - d_gt| < delta metres):",
        "",
        "| method | source | scenes | inst Chamfer-L1 mm | inst F@1cm | inst F@2cm | scene 1 cm | 2 cm | 5 cm "
        "| inst 1 cm | 2 cm | 5 cm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    tight_abs = [f"{w}_abs_{t:.2f}m" for w in ("scene", "inst") for t in (0.01, 0.02, 0.05)]
    for (preset, source), rs in groups.items():
        surf = [_mean(rs, k) for k in SURFACE_KEYS]
        ab = [_mean(rs, k) for k in tight_abs]
        table[f"{preset}/{source}"].update(dict(zip(SURFACE_KEYS, surf, strict=True)))
        cells = [f"{surf[0]:.1f}", f"{surf[1]:.3f}", f"{surf[2]:.3f}"] if source == "mesh" else ["-"] * 3
        lines.append(f"| {preset} | {source} | {len(rs)} | " + " | ".join(cells) + f" | {_cells(ab)} |")
    return lines


def _wide_table(groups: dict[tuple, list[dict]], table: dict) -> list[str]:
    """The wide absolute depth accuracies (10 and 20 cm)."""
    lines = [
        "",
        "Absolute thresholds, wide (|d - d_gt| < delta metres):",
        "",
        "| method | source | scene 10 cm | 20 cm | inst 10 cm | 20 cm |",
        "|---|---|---|---|---|---|",
    ]
    wide_abs = [f"{w}_abs_{t:.2f}m" for w in ("scene", "inst") for t in (0.10, 0.20)]
    for (preset, source), rs in groups.items():
        table[f"{preset}/{source}"].update({k: _mean(rs, k) for k in ABS_KEYS})
        lines.append(f"| {preset} | {source} | {_cells([_mean(rs, k) for k in wide_abs])} |")
    return lines


def _per_count_table(groups: dict[tuple, list[dict]]) -> list[str]:
    """Appendix E's layout: a row per method, source and object count, with the tight instance metrics."""
    lines = [
        "",
        "Per object count (Appendix E layout, with the tight instance metrics):",
        "",
        "| method | source | objects | scene d0.05 | d0.10 | d0.20 | inst d0.05 | d0.10 | d0.20 | mask IoU "
        "| Chamfer mm | F@1cm | F@2cm | s/scene |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (preset, source), rs in groups.items():
        for n in sorted({int(r["objects"]) for r in rs}):
            sub = [r for r in rs if int(r["objects"]) == n]
            means = [_mean(sub, k) for k in METRIC_KEYS]
            surf = [f"{_mean(sub, k):.3f}" for k in SURFACE_KEYS] if source == "mesh" else ["-"] * 3
            if source == "mesh":
                surf[0] = f"{_mean(sub, 'chamfer_mm'):.1f}"
            secs = _mean(sub, "scene_s")
            lines.append(f"| {preset} | {source} | {n} | {_cells(means)} | " + " | ".join(surf) + f" | {secs:.1f} |")
    return lines


def pictures_section(out: Path) -> str:
    """Markdown links to the scene pictures (ground truth, prediction and per-pixel error side by side)."""
    pngs = sorted((out / "pictures").glob("*.png")) if (out / "pictures").is_dir() else []
    if not pngs:
        return ""
    lines = ["", "", "Pictures (ground truth, prediction and per-pixel |error|, 4 of the 80 views):", ""]
    lines += [f"![{p.stem}](pictures/{p.name})" for p in pngs]
    return "\n".join(lines)


def _run_label(folder: Path, rows: list[dict]) -> str:
    """A run's method name: its preset, with "(rgb)" when it scored the two images alone."""
    preset = next((r["preset"] for r in rows if r.get("preset")), folder.name)
    try:
        mode = json.loads((folder / "config.json").read_text()).get("settings", {}).get("obs_mode", "rgb+masks")
    except (OSError, ValueError):
        mode = "rgb+masks"
    return f"{preset} (rgb)" if mode == "rgb" else preset


def compare_runs(folders: list[Path], common: bool = True) -> tuple[str, dict]:
    """Side by side: the rows of several recon-bench folders, restricted to the scenes every run has.

    Runs stop and resume, so their scene sets differ; comparing means over different scenes
    mixes the method's effect with the scenes'. With `common`, only the (objects, seed) pairs
    that every run scored are kept, and the table says how many.
    """
    if len(folders) < 1:
        raise ValueError("name at least one recon-bench folder")
    runs, labels = [], []
    for folder in folders:
        rows = read_rows(Path(folder) / "scenes.csv")  # failed scenes too: they count as 0
        if all(is_failed(r) for r in rows):
            raise ValueError(f"{folder} has no scored scenes (no scenes.csv rows); is it a recon-bench folder?")
        runs.append(rows)
        labels.append(_run_label(Path(folder), rows))
    for i, rows in enumerate(runs):  # a row per run: the same preset twice (masks and RGB, two versions) stays apart
        label = labels[i] if labels.count(labels[i]) == 1 else f"{labels[i]} [{Path(folders[i]).name}]"
        for r in rows:
            r["preset"] = label
    keys = [{(split_of(r), int(r["objects"]), int(r["seed"])) for r in rows} for rows in runs]
    shared = set.intersection(*keys) if common else set.union(*keys)
    if not shared:
        raise ValueError("the runs share no scene; run them on the same --objects and --scenes, or pass --all")
    rows = [r for rs in runs for r in rs if (split_of(r), int(r["objects"]), int(r["seed"])) in shared]
    table, data = summarize(rows)
    counts = sorted({n for _, n, _ in shared})
    what = "scenes common to all runs" if common else "all scenes of each run"
    head = f"{len(shared)} {what} (object counts {', '.join(map(str, counts))}) from: " + ", ".join(map(str, folders))
    return head + "\n\n" + table, data | {"scenes": sorted(shared)}
