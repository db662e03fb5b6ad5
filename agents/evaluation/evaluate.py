"""`dreamgrasp eval`: many seeded episodes into a run folder (config, CSV rows, summary, plot); resumable.

The episodes are either `objects` x `episodes` seeds from `seed0`, or a named protocol's published
scenes (`EvalSettings.for_protocol`), checked against the env before anything runs."""

from __future__ import annotations

import json
import platform
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path

from agents.evaluation.backends import run_specs
from agents.evaluation.episode import EpisodeSpec
from agents.evaluation.results import RowWriter, RunLock, read_rows, repair
from agents.evaluation.stats import summarize
from agents.interrupt import Interrupted
from dreamgrasp_env.objects.library import OBJECT_SPLITS

IDENTITY_KEYS = ("env", "agent", "object_split", "image_size", "protocol", "obs_mode")  # a run folder holds one
IDENTITY_DEFAULTS = {"obs_mode": "rgb+masks"}  # for run folders written before the key existed


SPLITS = OBJECT_SPLITS

OBS_MODES = ("rgb+masks", "rgb")  # the env's (dreamgrasp_env.envs.shelf_env.OBS_MODES)


@dataclass
class EvalSettings:
    env: str
    agent: str
    out: Path
    objects: list[int] = field(default_factory=lambda: [2, 4])
    episodes: int = 20
    seed0: int = 0
    split: str = "test"
    obs_mode: str = "rgb+masks"  # "rgb": no simulator masks in the observation (the agent segments the images)
    image_size: int | None = None  # default: 64 for the oracle (it never looks), 256 for recon agents
    backend: str = "serial"
    workers: int = 2
    overwrite: bool = False
    progress: bool = True
    time_limit_s: float | None = None  # per episode; None: none
    seeds: list[int] | None = None  # these seeds instead of `episodes` from `seed0` (a protocol's)
    protocol: str | None = None  # the protocol the seeds come from: its first scene is checked before running

    @classmethod
    def for_protocol(cls, name: str, agent: str, out: Path, limit: int | None = None, **kw) -> EvalSettings:
        """The settings of a protocol's scenes (the first `limit` of them; all by default)."""
        from agents.evaluation.protocols import get_protocol

        p = get_protocol(name)
        if limit is not None and not 1 <= limit <= len(p.seeds):
            raise ValueError(f"--limit: {limit} is not within 1..{len(p.seeds)} (the scenes of {name})")
        seeds = list(p.seeds[:limit])
        return cls(
            p.env,
            agent,
            out,
            objects=[p.objects],
            episodes=len(seeds),
            seed0=seeds[0],
            split=p.split,
            seeds=seeds,
            protocol=name,
            **kw,
        )

    @property
    def seed_list(self) -> list[int]:
        return list(self.seeds) if self.seeds is not None else list(range(self.seed0, self.seed0 + self.episodes))

    def title(self) -> str:
        seen = "" if self.obs_mode == "rgb+masks" else ", from RGB alone"
        if not self.protocol:
            return f"{self.env}, agent {self.agent}{seen}, split {self.split}"
        from agents.evaluation.protocols import get_protocol

        p = get_protocol(self.protocol)
        part = (
            ""
            if len(self.seed_list) == len(p.seeds)
            else f" (first {len(self.seed_list)} of its {len(p.seeds)} scenes: not the full protocol)"
        )
        return f"protocol {p.name}{part}: {p.describe()}, agent {self.agent}{seen}"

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
        if self.seeds is not None:
            if not self.seeds or min(self.seeds) < 0:
                raise ValueError(f"seeds: need at least one non-negative seed, got {self.seeds}")
        elif self.episodes < 1:
            raise ValueError(f"--episodes: need at least one episode, got {self.episodes}")
        elif self.seed0 < 0:
            raise ValueError(f"--seed0: seeds are non-negative, got {self.seed0}")
        if self.split not in SPLITS:
            raise ValueError(f"--split: {self.split!r} is not one of {', '.join(SPLITS)}")
        if self.obs_mode not in OBS_MODES:
            raise ValueError(f"--obs-mode: {self.obs_mode!r} is not one of {', '.join(OBS_MODES)}")
        if self.obs_mode == "rgb" and task_of(self.env) == "retrieval":
            from agents.registry import resolves_target

            if not resolves_target(self.agent):
                raise ValueError(
                    f"--agent: {self.agent!r} cannot resolve the target prompt (info['target'] point/text), and with "
                    "--obs-mode rgb the env gives no target id; give the factory resolves_target = True once its "
                    "agent reads the point or text"
                )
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


def task_of(env_id: str) -> str:
    """The task an env id runs ("declutter", "retrieval"; ValueError for an unknown id)."""
    import importlib

    import gymnasium as gym

    import dreamgrasp_env

    if env_id not in dreamgrasp_env.ENV_IDS:
        raise ValueError(f"unknown env {env_id!r}; known: {', '.join(dreamgrasp_env.ENV_IDS)}")
    module, cls = gym.spec(env_id).entry_point.split(":")
    return str(getattr(importlib.import_module(module), cls).task_name)


class RunFolderError(ValueError):
    """The run folder holds another run's results."""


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


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version(), "commit": source_commit()}
    for pkg in (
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
    ):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def run_eval(s: EvalSettings) -> list[dict]:
    """Run (or resume) the episodes of `s` into `s.out`; returns the per-(env, object count) summary.

    The folder is locked while the run writes it; rows are appended whole as episodes finish, and a
    rerun of the same command resumes, skipping the (objects, seed) pairs already done; a stop (SIGINT,
    SIGTERM) raises `agents.interrupt.Interrupted` saying how many episodes are done. A protocol run
    first resets its first scene and raises `ProtocolError` (nothing written) when the env no longer
    gives the published instances.
    """
    from tqdm import tqdm

    s.check()
    image_size = s.image_size or (64 if s.agent == "oracle" else 256)
    out = s.out
    config = {
        "env": s.env,
        "agent": s.agent,
        "object_split": s.split,
        "image_size": image_size,
        "protocol": s.protocol,
        "obs_mode": s.obs_mode,
    }
    cfg_path, csv_path = out / "config.json", out / "episodes.csv"
    if cfg_path.exists() and not s.overwrite:
        old = json.loads(cfg_path.read_text())
        was = {k: old.get(k, IDENTITY_DEFAULTS.get(k)) for k in IDENTITY_KEYS}
        differ = [f"{k} {was[k]!r} here, {config[k]!r} now" for k in IDENTITY_KEYS if was[k] != config[k]]
        if differ:
            raise RunFolderError(
                f"{out} holds results of another run ({'; '.join(differ)}); use --overwrite or another --out"
            )
    seeds = s.seed_list
    if s.protocol:
        from agents.evaluation.protocols import check_published, get_protocol

        check_published(get_protocol(s.protocol), seeds[0])
    with RunLock(out):
        if s.overwrite:
            csv_path.unlink(missing_ok=True)
        record = config | {
            "objects": s.objects,
            "episodes": s.episodes,
            "seed0": s.seed0,
            "backend": s.backend,
            "workers": s.workers,
            "time_limit_s": s.time_limit_s,
            "versions": versions(),
        }
        if s.seeds is not None:
            record["seeds"] = seeds
        atomic_write_text(cfg_path, json.dumps(record, indent=2))
        done = {(int(r["objects"]), int(r["seed"])) for r in repair(csv_path)}
        specs = [
            EpisodeSpec(s.env, s.agent, n, seed, s.split, s.obs_mode)
            for n in s.objects
            for seed in seeds
            if (n, seed) not in done
        ]
        if done:
            print(f"resuming: {len(done)} episodes already in {csv_path}, {len(specs)} to run")
        t = time.perf_counter()
        try:
            with (
                RowWriter(csv_path) as writer,
                tqdm(total=len(specs), desc=f"{s.env} {s.agent}", disable=not s.progress) as bar,
            ):

                def on_row(row: dict) -> None:
                    writer.write(row)
                    bar.update(1)

                run_specs(specs, s.backend, s.workers, image_size, on_row, s.time_limit_s)
        except Interrupted as stop:  # the rows written so far stay; the same command runs the rest
            wanted = {(n, seed) for n in s.objects for seed in seeds}
            got = {(int(r["objects"]), int(r["seed"])) for r in read_rows(csv_path)} & wanted
            stop.progress = f"{len(got)} of {len(wanted)} episodes done; run the same command to resume"
            raise
        rows = [r for r in read_rows(csv_path) if int(r["objects"]) in s.objects]
        if s.seeds is not None:  # a protocol's scenes only (an earlier --limit run into this folder included)
            rows = [r for r in rows if int(r["seed"]) in set(seeds)]
        summary = summarize(rows)
        write_summary(out, record, summary, time.perf_counter() - t, s.title())
    return summary


def atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


PLAN_S_NOTE = (
    "planning s / decision: median and 90th percentile over every decision of the episodes "
    "(rows' decision_s; rows written before it count with their episode mean)"
)


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "-" if x is None else format(x, spec)  # None: no episode made a decision


def summary_table(summary: list[dict]) -> str:
    """Markdown: success per (env, objects), then per group the failure table, largest row first."""
    md = [
        "| env | objects | episodes | success rate | 95% CI | mean steps | planning s / decision, median | p90 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in summary:
        md.append(
            f"| {r['env'].split('/')[-1]} | {r['objects']} | {r['episodes']} | {r['success_rate']:.2f} | "
            f"[{r['ci95_low']:.2f}, {r['ci95_high']:.2f}] | {r['mean_steps']:.1f} | "
            f"{_fmt(r['plan_s_per_decision_median'])} | {_fmt(r['plan_s_per_decision_p90'])} |"
        )
    md += ["", f"*{PLAN_S_NOTE}.*"]
    for r in summary:
        failed = r["episodes"] - r["successes"]
        md += [
            "",
            f"Failures, {r['env'].split('/')[-1]} with {r['objects']} objects: {failed} of {r['episodes']} "
            "episodes" + ("." if failed else " (none)."),
        ]
        if failed:
            md += ["", "| failure | detail | phase | episodes | share of episodes |", "|---|---|---|---|---|"]
            md += [
                f"| {f['failure']} | {f['detail'] or '-'} | {f['phase'] or '-'} | {f['episodes']} | "
                f"{f['fraction']:.2f} |"
                for f in r["failure_table"]
            ]
    return "\n".join(md)


def write_summary(out: Path, config: dict, summary: list[dict], wall_s: float, title: str) -> None:
    """summary.md, summary.json and success_rate.png in the run folder."""
    table = summary_table(summary)
    atomic_write_text(out / "summary.md", f"# {title}\n\n{table}\n")
    data = {"config": config, "rows": summary, "wall_s": wall_s, "notes": {"plan_s_per_decision": PLAN_S_NOTE}}
    atomic_write_text(out / "summary.json", json.dumps(data, indent=2))
    plot_success(summary, out / "success_rate.png", title)


def plot_success(summary: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [r["objects"] for r in summary]
    y = [r["success_rate"] for r in summary]
    # Clipped at zero: a rate of exactly 0 or 1 must not give a negative bar through rounding.
    err = [
        [max(0.0, r["success_rate"] - r["ci95_low"]) for r in summary],
        [max(0.0, r["ci95_high"] - r["success_rate"]) for r in summary],
    ]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.errorbar(x, y, yerr=err, marker="o", capsize=4)
    ax.set(xlabel="objects", ylabel="success rate", ylim=(0, 1.05), xticks=x)
    ax.set_title("\n".join(textwrap.wrap(title, 60)), fontsize=7)  # protocol titles run past the figure's width
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path.with_name(path.stem + ".tmp.png"), dpi=120)
    path.with_name(path.stem + ".tmp.png").replace(path)
    plt.close(fig)
