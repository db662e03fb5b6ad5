"""`dreamgrasp eval`: many seeded episodes into a run folder (config, CSV rows, summary, plot); resumable."""

from __future__ import annotations

import csv
import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.evaluation.backends import run_specs
from agents.evaluation.episode import ROW_FIELDS, EpisodeSpec
from agents.evaluation.results import read_rows, upgrade_header
from agents.evaluation.stats import summarize

IDENTITY_KEYS = ("env", "agent", "object_split", "image_size")  # a run folder holds one of each


@dataclass
class EvalSettings:
    env: str
    agent: str
    out: Path
    objects: list[int] = field(default_factory=lambda: [2, 4])
    episodes: int = 20
    seed0: int = 0
    split: str = "test"
    image_size: int | None = None  # default: 64 for the oracle (it never looks), 256 for recon agents
    backend: str = "serial"
    workers: int = 2
    overwrite: bool = False
    progress: bool = True


class RunFolderError(ValueError):
    """The run folder holds another run's results."""


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("dreamgrasp", "gymnasium", "pybullet", "numpy", "trimesh", "coacd", "python-fcl", "ruckig", "torch"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def run_eval(s: EvalSettings) -> list[dict]:
    """Run (or resume) the episodes of `s` into `s.out`; returns the per-object-count summary."""
    from tqdm import tqdm

    image_size = s.image_size or (64 if s.agent == "oracle" else 256)
    out = s.out
    out.mkdir(parents=True, exist_ok=True)
    config = {"env": s.env, "agent": s.agent, "object_split": s.split, "image_size": image_size,
              "versions": versions()}  # fmt: skip
    cfg_path, csv_path = out / "config.json", out / "episodes.csv"
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        same = all(old.get(k) == config[k] for k in IDENTITY_KEYS)
        if not same and not s.overwrite:
            raise RunFolderError(
                f"{out} holds results of another run ({old.get('env')}, {old.get('agent')}); "
                "use --overwrite or another --out"
            )
        if s.overwrite:
            csv_path.unlink(missing_ok=True)
    cfg_path.write_text(json.dumps(config, indent=2))
    upgrade_header(csv_path)
    done = {(int(r["objects"]), int(r["seed"])) for r in read_rows(csv_path)}
    specs = [
        EpisodeSpec(s.env, s.agent, n, s.seed0 + i, s.split)
        for n in s.objects
        for i in range(s.episodes)
        if (n, s.seed0 + i) not in done
    ]
    if done:
        print(f"resuming: {len(done)} episodes already in {csv_path}, {len(specs)} to run")
    new_file = not csv_path.exists()
    t = time.perf_counter()
    with csv_path.open("a", newline="") as f, tqdm(total=len(specs), desc=f"{s.env} {s.agent}",
                                                   disable=not s.progress) as bar:  # fmt: skip
        writer = csv.DictWriter(f, fieldnames=ROW_FIELDS, extrasaction="ignore")
        if new_file:
            writer.writeheader()

        def on_row(row: dict) -> None:
            writer.writerow(row)
            f.flush()
            bar.update(1)

        run_specs(specs, s.backend, s.workers, image_size, on_row)
    rows = sorted(read_rows(csv_path), key=lambda r: (int(r["objects"]), int(r["seed"])))
    summary = summarize(rows)
    write_summary(out, config, summary, time.perf_counter() - t, f"{s.env}, agent {s.agent}, split {s.split}")
    return summary


def summary_table(summary: list[dict]) -> str:
    md = [
        "| objects | episodes | success rate | 95% CI | mean steps | planning s / decision | failures |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        md.append(
            f"| {r['objects']} | {r['episodes']} | {r['success_rate']:.2f} | "
            f"[{r['ci95_low']:.2f}, {r['ci95_high']:.2f}] | {r['mean_steps']:.1f} | "
            f"{r['mean_plan_s_per_decision']:.2f} | {r['failure_reasons']} |"
        )
    return "\n".join(md)


def write_summary(out: Path, config: dict, summary: list[dict], wall_s: float, title: str) -> None:
    """summary.md, summary.json and success_rate.png in the run folder."""
    table = summary_table(summary)
    (out / "summary.md").write_text(f"# {title}\n\n{table}\n")
    (out / "summary.json").write_text(json.dumps({"config": config, "rows": summary, "wall_s": wall_s}, indent=2))
    plot_success(summary, out / "success_rate.png", title)


def plot_success(summary: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["objects"] for r in summary]
    y = [r["success_rate"] for r in summary]
    err = [[r["success_rate"] - r["ci95_low"] for r in summary], [r["ci95_high"] - r["success_rate"] for r in summary]]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.errorbar(x, y, yerr=err, marker="o", capsize=4)
    ax.set(xlabel="objects", ylabel="success rate", ylim=(0, 1.05), title=title, xticks=x)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
