"""`dreamgrasp eval`: many seeded episodes into a run folder (config, CSV rows, summary, plot); resumable.

The episodes are either `objects` x `episodes` seeds from `seed0`, or a named protocol's published
scenes (`EvalSettings.for_protocol`), checked against the env before anything runs."""

from __future__ import annotations

import io
import json
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from agents.evaluation.backends import run_specs
from agents.evaluation.episode import EpisodeSpec
from agents.evaluation.replays import EPISODES_DIR
from agents.evaluation.results import EPISODES
from agents.evaluation.rows import counted
from agents.evaluation.run_folder import RunFolder, atomic_write, atomic_write_json
from agents.evaluation.stats import summarize
from agents.interrupt import Interrupted
from dreamgrasp_env.objects.library import OBJECT_SPLITS

if TYPE_CHECKING:
    from recon.config import ReconConfig

# For run folders written before the key existed.
IDENTITY_DEFAULTS = {"obs_mode": "rgb+masks", "recon": None, "target_by": None, "clip_weights": None}


SPLITS = OBJECT_SPLITS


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
    # A recon agent's resolved config (None: its preset merged with recon_overrides, resolved by run_eval). The
    # episodes' workers build the agent from it, and config.json records it; recon_overrides (the --set items,
    # nested) are recorded beside it as data, the agent keeps its name.
    recon: ReconConfig | None = None
    recon_overrides: dict = field(default_factory=dict)
    # Retrieval, built-in agents: how the agent resolves the env's prompt (RetrievalConfig.target_by; None: by obs
    # mode) and, for "clip", the local CLIP folder. Both are part of the run folder's identity.
    target_by: str | None = None
    clip_weights: str | None = None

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
        if self.target_by is not None:
            seen += f", target by {self.target_by}"
        if self.recon_overrides:
            seen = f" (--set {' '.join(flat_overrides(self.recon_overrides))}){seen}"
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
        from agents.registry import AgentSpec
        from dreamgrasp_env.envs.shelf_env import OBS_MODES  # here: importing the env module loads pybullet

        lo, hi = object_range(self.env)
        agent = AgentSpec.parse(self.agent)
        agent.check()
        if (self.recon is not None or self.recon_overrides) and agent.kind != "recon":
            raise ValueError(f"--set: agent {self.agent!r} has no recon config; --set is for recon agents")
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
        check_target_by(self.env, self.agent, self.obs_mode, self.target_by, self.clip_weights)
        if self.image_size is not None and not 16 <= self.image_size <= 2048:
            raise ValueError(f"--image-size: {self.image_size} is not within 16..2048")
        if self.backend not in BACKENDS:
            raise ValueError(f"--backend: {self.backend!r} is not one of {', '.join(BACKENDS)}")
        if self.workers < 1:
            raise ValueError(f"--workers: need at least one worker, got {self.workers}")
        if self.time_limit_s is not None and self.time_limit_s <= 0:
            raise ValueError(f"--time-limit: must be positive, got {self.time_limit_s}")


def _env_class(env_id: str) -> tuple[type, object]:
    """The env class an id makes and its module (ValueError naming the known ids for an unknown one)."""
    import importlib

    import gymnasium as gym

    import dreamgrasp_env

    if env_id not in dreamgrasp_env.ENV_IDS:
        raise ValueError(f"unknown env {env_id!r}; known: {', '.join(dreamgrasp_env.LATEST_ENV_IDS)}")
    module, cls = gym.spec(env_id).entry_point.split(":")
    mod = importlib.import_module(module)
    return getattr(mod, cls), mod


def object_range(env_id: str) -> tuple[int, int]:
    """The object counts an env id accepts (ValueError for an unknown id)."""
    cls, mod = _env_class(env_id)
    return int(cls.min_objects), int(mod.MAX_OBJECTS)


def task_of(env_id: str) -> str:
    """The task an env id runs ("declutter", "retrieval"; ValueError for an unknown id)."""
    return str(_env_class(env_id)[0].task_name)


def check_target_by(env: str, agent: str, obs_mode: str, target_by: str | None, clip_weights) -> None:
    """`--target-by` and `--clip-weights` against the env's task, the agent and the obs mode: a one-line ValueError
    naming the option (the CLIP folder's files checked too) before anything runs."""
    from agents.perception.target import TARGET_BY
    from agents.registry import AgentSpec

    if clip_weights is not None and target_by != "clip":
        raise ValueError("--clip-weights: only with --target-by clip")
    if target_by is None:
        return
    if target_by not in TARGET_BY:
        raise ValueError(f"--target-by: {target_by!r} is not one of {', '.join(TARGET_BY)}")
    if task_of(env) != "retrieval":
        raise ValueError(f"--target-by: only for a retrieval env, not {env}")
    if AgentSpec.parse(agent).kind == "factory":
        raise ValueError(f"--target-by: agent {agent!r} is a factory, which resolves the target itself")
    if target_by == "id" and obs_mode == "rgb":
        raise ValueError(
            "--target-by: id needs --obs-mode rgb+masks (from RGB alone the env gives no simulator id); "
            "choose point, text or clip"
        )
    if target_by == "clip":
        if clip_weights is None:
            raise ValueError("--target-by: clip needs --clip-weights DIR (a local CLIP folder, Hugging Face layout)")
        from agents.perception.clip import ClipWeightsError, check_clip_folder

        try:
            check_clip_folder(clip_weights)
        except (ClipWeightsError, ImportError) as error:
            raise ValueError(f"--clip-weights: {error}") from None


def flat_overrides(overrides: dict, prefix: str = "") -> list[str]:
    """Nested recon overrides as `--set` items: {"coarse": {"iterations": 3}} -> ["coarse.iterations=3"]."""
    items = []
    for key, value in overrides.items():
        if isinstance(value, dict):
            items += flat_overrides(value, f"{prefix}{key}.")
        else:
            items.append(f"{prefix}{key}={value if isinstance(value, str) else json.dumps(value)}")
    return items


def _renamed_env(key: str, was: object, now: object) -> str:
    """Words for a run folder written under an env id that is now out of date (a protocol's env moved on)."""
    import dreamgrasp_env

    if key != "env":
        return ""
    current = dreamgrasp_env.DEPRECATED_ENV_IDS.get(was)
    return f": {was} is out of date, {current} is its current version" if current == now else ""


def run_eval(s: EvalSettings) -> list[dict]:
    """Run (or resume) the episodes of `s` into `s.out`; returns the per-(env, object count) summary.

    The folder is locked while the run writes it; rows are appended whole as episodes finish, and a
    rerun of the same command resumes, skipping the (objects, seed) pairs already done; a stop (SIGINT,
    SIGTERM) raises `agents.interrupt.Interrupted` saying how many episodes are done. A protocol run
    first resets its first scene and raises `ProtocolError` (nothing written) when the env no longer
    gives the published instances.
    """
    from agents.registry import AgentSpec

    s.check()
    image_size = s.image_size or (64 if s.agent == "oracle" else 256)
    recon = s.recon if s.recon is not None else AgentSpec.parse(s.agent).recon_config(s.recon_overrides)
    clip = str(Path(s.clip_weights).resolve()) if s.clip_weights is not None else None  # any cwd finds it
    identity = {  # a run folder holds one run: these must match for a rerun to resume
        "env": s.env,
        "agent": s.agent,
        "object_split": s.split,
        "image_size": image_size,
        "protocol": s.protocol,
        "obs_mode": s.obs_mode,
        "recon": None if recon is None else recon.to_dict(),  # the resolved config (--set included)
        "target_by": s.target_by,
        "clip_weights": clip,
    }
    folder = RunFolder(
        s.out, identity, EPISODES, overwrite=s.overwrite, defaults=IDENTITY_DEFAULTS, explain=_renamed_env
    )
    folder.check()  # another run's folder is refused before the protocol's scene is even reset
    seeds = s.seed_list
    if s.protocol:
        from agents.evaluation.protocols import check_published, get_protocol

        check_published(get_protocol(s.protocol), seeds[0])
    with folder:
        settings = {
            "objects": s.objects,
            "episodes": s.episodes,
            "seed0": s.seed0,
            "backend": s.backend,
            "workers": s.workers,
            "time_limit_s": s.time_limit_s,
            "recon_overrides": s.recon_overrides,  # the --set items as data (the agent keeps its name)
        }
        record = folder.write_config(identity | settings | ({"seeds": seeds} if s.seeds is not None else {}))
        if s.overwrite:  # the old run's episode folders go with its rows
            import shutil

            shutil.rmtree(folder.path / EPISODES_DIR, ignore_errors=True)
        t = time.perf_counter()
        _run_episodes(s, folder, image_size, recon, clip)
        rows = [r for r in folder.rows() if int(r["objects"]) in s.objects]
        if s.seeds is not None:  # a protocol's scenes only (an earlier --limit run into this folder included)
            rows = [r for r in rows if int(r["seed"]) in set(seeds)]
        summary = summarize(rows)
        write_summary(s.out, record, summary, time.perf_counter() - t, s.title())
    return summary


def _run_episodes(
    s: EvalSettings, folder: RunFolder, image_size: int, recon: ReconConfig | None, clip: str | None
) -> None:
    """The episodes not yet in the folder, each row appended as it finishes; a recon agent's workers get its
    resolved config in the spec, a retrieval agent's the target choice (and the CLIP folder, made absolute)."""
    from tqdm import tqdm

    folder.resume()
    wanted = [(n, seed) for n in s.objects for seed in s.seed_list]
    specs = [
        EpisodeSpec(s.env, s.agent, n, seed, s.split, s.obs_mode, recon, s.target_by, clip)
        for n, seed in folder.todo(wanted)
    ]
    if folder.done:
        print(f"resuming: {len(folder.done)} episodes already in {folder.rows_path}, {len(specs)} to run")
    try:
        with tqdm(total=len(specs), desc=f"{s.env} {s.agent}", disable=not s.progress) as bar:

            def on_row(row: dict) -> None:
                folder.append([row])
                bar.update(1)

            run_specs(specs, s.backend, s.workers, image_size, on_row, s.time_limit_s, folder.path / EPISODES_DIR)
    except Interrupted as stop:  # the rows written so far stay; the same command runs the rest
        stop.progress = folder.progress(wanted)
        raise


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
            f"Failures, {r['env'].split('/')[-1]} with {counted(r['objects'], 'object')}: {failed} of {r['episodes']} "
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
    atomic_write(out / "summary.md", f"# {title}\n\n{table}\n")
    data = {"config": config, "rows": summary, "wall_s": wall_s, "notes": {"plan_s_per_decision": PLAN_S_NOTE}}
    atomic_write_json(out / "summary.json", data)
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
    png = io.BytesIO()
    fig.savefig(png, format="png", dpi=120)
    plt.close(fig)
    atomic_write(path, png.getvalue())
