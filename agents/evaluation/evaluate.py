"""`dreamgrasp eval`: many seeded episodes into a run folder (config, CSV rows, summary, plot); resumable."""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.evaluation.backends import run_specs
from agents.evaluation.episode import EpisodeSpec
from agents.evaluation.results import RowWriter, RunLock, read_rows, repair
from agents.evaluation.stats import summarize

IDENTITY_KEYS = ("env", "agent", "object_split", "image_size")  # a run folder holds one of each


SPLITS = ("train", "test", "all")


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
    time_limit_s: float | None = None  # per episode; None: none

    def check(self) -> None:
        """Raise ValueError naming the first bad setting, before anything is written."""
        from agents.evaluation.backends import BACKENDS
        from agents.registry import check_agent_name

        lo, hi = object_range(self.env)
        check_agent_name(self.agent)
        if not self.objects:
            raise ValueError("--objects: name at least one object count")
        for n in self.objects:
            if not lo <= n <= hi:
                raise ValueError(f"--objects: {n} is not within {lo}..{hi} for {self.env}")
        if self.episodes < 1:
            raise ValueError(f"--episodes: need at least one episode, got {self.episodes}")
        if self.seed0 < 0:
            raise ValueError(f"--seed0: seeds are non-negative, got {self.seed0}")
        if self.split not in SPLITS:
            raise ValueError(f"--split: {self.split!r} is not one of {', '.join(SPLITS)}")
        if self.image_size is not None and not 16 <= self.image_size <= 2048:
            raise ValueError(f"--image-size: {self.image_size} is not within 16..2048")
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend: {self.backend!r} is not one of {', '.join(BACKENDS)}")
        if self.workers < 1:
            raise ValueError(f"--workers: need at least one worker, got {self.workers}")
        if self.time_limit_s is not None and self.time_limit_s <= 0:
            raise ValueError(f"--time-limit: must be positive, got {self.time_limit_s}")


def object_range(env_id: str) -> tuple[int, int]:
    """The object counts an env id accepts (ValueError for an unknown id)."""
    import importlib

    import gymnasium as gym

    import dreamgrasp_env

    if env_id not in dreamgrasp_env.ENV_IDS:
        raise ValueError(f"unknown env {env_id!r}; known: {', '.join(dreamgrasp_env.ENV_IDS)}")
    module, cls = gym.spec(env_id).entry_point.split(":")
    mod = importlib.import_module(module)
    return int(getattr(mod, cls).min_objects), int(mod.MAX_OBJECTS)


class RunFolderError(ValueError):
    """The run folder holds another run's results."""


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("dreamgrasp", "gymnasium", "pybullet", "numpy", "scipy", "trimesh", "coacd", "python-fcl", "ruckig",
                "torch"):  # fmt: skip
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def run_eval(s: EvalSettings) -> list[dict]:
    """Run (or resume) the episodes of `s` into `s.out`; returns the per-object-count summary.

    The folder is locked while the run writes it; rows are appended whole as episodes finish, and a
    rerun of the same command resumes, skipping the (objects, seed) pairs already done.
    """
    from tqdm import tqdm

    s.check()
    image_size = s.image_size or (64 if s.agent == "oracle" else 256)
    out = s.out
    config = {"env": s.env, "agent": s.agent, "object_split": s.split, "image_size": image_size}
    cfg_path, csv_path = out / "config.json", out / "episodes.csv"
    if cfg_path.exists() and not s.overwrite:
        old = json.loads(cfg_path.read_text())
        differ = [f"{k} {old.get(k)!r} here, {config[k]!r} now" for k in IDENTITY_KEYS if old.get(k) != config[k]]
        if differ:
            raise RunFolderError(f"{out} holds results of another run ({'; '.join(differ)}); "
                                 "use --overwrite or another --out")  # fmt: skip
    with RunLock(out):
        if s.overwrite:
            csv_path.unlink(missing_ok=True)
        record = config | {"objects": s.objects, "episodes": s.episodes, "seed0": s.seed0, "backend": s.backend,
                           "workers": s.workers, "time_limit_s": s.time_limit_s, "versions": versions()}  # fmt: skip
        atomic_write_text(cfg_path, json.dumps(record, indent=2))
        done = {(int(r["objects"]), int(r["seed"])) for r in repair(csv_path)}
        specs = [
            EpisodeSpec(s.env, s.agent, n, s.seed0 + i, s.split)
            for n in s.objects
            for i in range(s.episodes)
            if (n, s.seed0 + i) not in done
        ]
        if done:
            print(f"resuming: {len(done)} episodes already in {csv_path}, {len(specs)} to run")
        t = time.perf_counter()
        with RowWriter(csv_path) as writer, tqdm(total=len(specs), desc=f"{s.env} {s.agent}",
                                                 disable=not s.progress) as bar:  # fmt: skip

            def on_row(row: dict) -> None:
                writer.write(row)
                bar.update(1)

            run_specs(specs, s.backend, s.workers, image_size, on_row, s.time_limit_s)
        rows = [r for r in read_rows(csv_path) if int(r["objects"]) in s.objects]
        summary = summarize(rows)
        write_summary(out, record, summary, time.perf_counter() - t, f"{s.env}, agent {s.agent}, split {s.split}")
    return summary


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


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
    atomic_write_text(out / "summary.md", f"# {title}\n\n{table}\n")
    atomic_write_text(out / "summary.json", json.dumps({"config": config, "rows": summary, "wall_s": wall_s}, indent=2))
    plot_success(summary, out / "success_rate.png", title)


def plot_success(summary: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["objects"] for r in summary]
    y = [r["success_rate"] for r in summary]
    # Clipped at zero: a rate of exactly 0 or 1 must not give a negative bar through rounding.
    err = [[max(0.0, r["success_rate"] - r["ci95_low"]) for r in summary],
           [max(0.0, r["ci95_high"] - r["success_rate"]) for r in summary]]  # fmt: skip
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.errorbar(x, y, yerr=err, marker="o", capsize=4)
    ax.set(xlabel="objects", ylabel="success rate", ylim=(0, 1.05), title=title, xticks=x)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path.with_name(path.stem + ".tmp.png"), dpi=120)
    path.with_name(path.stem + ".tmp.png").replace(path)
    plt.close(fig)
