"""Episodes and evaluation: one CSV row per episode, rates computed afterwards (VGN style).

Seeds are the episode identity: a row depends only on (env id, agent, objects, seed), so results
do not depend on order, worker count or backend.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

# Command-line agent -> recon preset ("recon:<preset>" names any preset in configs/recon/). The
# Zero123* and DreamGrasp agents use the built-in prior and the CPU-fast presets: no weights needed.
AGENT_PRESETS = {"cgc": "cgc", "zero123star": "zero123star_builtin_fast", "dreamgrasp": "dreamgrasp_builtin_fast"}
AGENTS = ("oracle", *AGENT_PRESETS)
ROW_FIELDS = [
    "env",
    "agent",
    "objects",
    "seed",
    "success",
    "steps",
    "collisions",
    "reason",
    "planning_s",
    "mean_plan_s",
    "execution_s",
    "sim_s",
    "decisions",
]


def check_agent_name(name: str) -> None:
    """Refuse an unknown agent name (with the list), before any episode starts."""
    if name in AGENTS:
        return
    if name.startswith("recon:"):
        from recon.config import available_presets

        if name[6:] in available_presets():
            return
        raise ValueError(f"unknown recon preset {name[6:]!r}; available: {', '.join(available_presets())}")
    raise ValueError(f"unknown agent {name!r}; known: {', '.join(AGENTS)}, recon:<preset>")


def make_perception(name: str, env):
    from agents.perception import OraclePerception, ReconPerception

    check_agent_name(name)
    if name == "oracle":
        return OraclePerception(env)
    return ReconPerception(preset_of(name))


def preset_of(name: str) -> str:
    """The recon preset behind a reconstruction-based agent name."""
    return AGENT_PRESETS.get(name, name[6:] if name.startswith("recon:") else name)


def checks_target_vs_obstacles(name: str) -> bool:
    """The paper's setting: the oracle and methods with the refinement stage check the carried target
    against the other objects; the baselines (no refinement, noisy instances) do not."""
    if name == "oracle":
        return True
    from recon.config import load_preset

    return load_preset(preset_of(name)).refine.iterations > 0


def make_agent(name: str, env, seed: int):
    """An agent by command-line name, for the env's task.

    Baselines without a refinement stage plan without target-vs-obstacle checks (the paper's setting:
    their noisy instances collide falsely); the oracle and DreamGrasp check them. The setting is in
    the agent's `config` and in every decision log.
    """
    from agents.planners.common import PlannerConfig
    from agents.planners.declutter import DeclutterAgent
    from agents.planners.retrieval import RetrievalAgent, RetrievalConfig

    perception = make_perception(name, env)
    checks = checks_target_vs_obstacles(name)
    task = env.unwrapped.task_name
    if task == "declutter":
        return DeclutterAgent(perception, PlannerConfig(check_target_vs_obstacles=checks), seed=seed)
    return RetrievalAgent(perception, RetrievalConfig(planner=PlannerConfig(check_target_vs_obstacles=checks)),
                          seed=seed)  # fmt: skip


@dataclass
class EpisodeSpec:
    env_id: str
    agent: str
    objects: int
    seed: int
    object_split: str = "test"


def run_episode(spec: EpisodeSpec, out: Path | None = None, image_size: int = 256) -> dict:
    """Run one episode; with `out`, save per-step pictures and a JSON log there."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401
    from agents.agent import NoPlan

    env = gym.make(
        spec.env_id,
        num_objects=spec.objects,
        object_split=spec.object_split,
        image_size=image_size,
        render_mode="rgb_array" if out else None,
    )
    agent = None
    row = {
        "env": spec.env_id,
        "agent": spec.agent,
        "objects": spec.objects,
        "seed": spec.seed,
        "success": False,
        "steps": 0,
        "collisions": 0,
        "reason": "",
        "planning_s": 0.0,
        "execution_s": 0.0,
        "sim_s": 0.0,
    }
    log: dict = {"spec": spec.__dict__, "steps": []}
    try:
        obs, info = env.reset(seed=spec.seed)
        log["labels"] = info["labels"]
        if out:
            _save_step(out, 0, obs, env.render(), None)
        agent = make_agent(spec.agent, env, spec.seed)
        log["perception"] = agent.perception.name
        log["planner_config"] = dataclasses.asdict(agent.config)
        done = False
        t = time.perf_counter()
        try:
            agent.reset(obs, info)
            row["planning_s"] += time.perf_counter() - t
            while not done:
                t = time.perf_counter()
                action = agent.act(obs, info)
                row["planning_s"] += time.perf_counter() - t
                t = time.perf_counter()
                obs, reward, terminated, truncated, step_info = env.step(action)
                row["execution_s"] += time.perf_counter() - t
                row["sim_s"] += step_info["sim_time"]
                row["steps"] += 1
                row["collisions"] += int(step_info["collision"])
                row["success"] = bool(step_info["is_success"])
                row["reason"] = step_info["reason"] or ""
                if step_info["collision"]:
                    row["reason"] = f"collision: {step_info['detail']}"
                if truncated and not terminated:
                    row["reason"] = f"step limit ({row['reason'] or 'ok'})"
                log["steps"].append(
                    {k: step_info[k] for k in ("reason", "detail", "grasped", "removed", "collision_bodies")}
                    | {"action": {k: np.asarray(v).round(5).tolist() for k, v in action.items()}}
                )
                if out:
                    _save_step(out, row["steps"], obs, env.render(), action["grasp"])
                done = terminated or truncated
        except NoPlan as err:
            row["reason"] = f"no plan: {err}"
        if row["success"]:
            row["reason"] = ""
    except Exception as err:  # recorded, not lost: the evaluation goes on
        row["reason"] = f"error: {type(err).__name__}: {err}"
        log["traceback"] = traceback.format_exc()
    finally:
        decisions = [d.as_dict() for d in agent.decisions] if agent is not None else []
        row["decisions"] = len(decisions)
        row["mean_plan_s"] = float(np.mean([d["planning_time"] for d in decisions])) if decisions else 0.0
        log["decisions"] = decisions
        log["row"] = row
        recon_result = getattr(agent.perception, "last", None) if agent is not None else None
        if recon_result is not None:
            log["recon"] = {"timings_s": recon_result.timings, "backend": recon_result.backend,
                            "guidance": recon_result.guidance, "gaussians": len(recon_result.model),
                            "instances": [i.id for i in recon_result.instances if not i.lost]}  # fmt: skip
        if agent is not None:
            agent.close()
        env.close()
    if out:
        (out / "episode.json").write_text(json.dumps(log, indent=2, default=_json_default))
    return row


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def _save_step(out: Path, k: int, obs: dict, frame: np.ndarray, grasp: np.ndarray | None) -> None:
    from PIL import Image, ImageDraw

    out.mkdir(parents=True, exist_ok=True)
    views = []
    for v in range(obs["rgb"].shape[0]):
        img = Image.fromarray(obs["rgb"][v])
        if grasp is not None:  # draw the grasp point and approach axis in each view
            K, T = obs["intrinsic_cv"][v], np.linalg.inv(obs["cam2world"][v])
            from dreamgrasp_env.utils.transforms import quat_to_matrix

            p = np.asarray(grasp[:3], dtype=float)
            z = quat_to_matrix(grasp[3:])[:, 2]
            pts = []
            for q in (p - 0.08 * z, p):
                c = T[:3, :3] @ q + T[:3, 3]
                if c[2] <= 0:
                    break
                pts.append((K[0, 0] * c[0] / c[2] + K[0, 2], K[1, 1] * c[1] / c[2] + K[1, 2]))
            if len(pts) == 2:
                d = ImageDraw.Draw(img)
                d.line(pts, fill=(255, 255, 0), width=2)
                d.ellipse([pts[1][0] - 3, pts[1][1] - 3, pts[1][0] + 3, pts[1][1] + 3], outline=(255, 0, 0), width=2)
        views.append(np.asarray(img))
    Image.fromarray(np.concatenate(views, axis=1)).save(out / f"step{k:02d}_views.png")
    if frame is not None:
        Image.fromarray(frame).save(out / f"step{k:02d}_third_person.png")


# ---------------------------------------------------------------------- evaluation
def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _run_spec(args: tuple[EpisodeSpec, int]) -> dict:
    spec, image_size = args
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    return run_episode(spec, None, image_size)


def run_specs(specs: list[EpisodeSpec], backend: str, workers: int, image_size: int, on_row) -> None:
    """Run episodes on a backend, calling on_row(row) as each finishes (any order)."""
    if backend == "serial":
        for s in specs:
            on_row(_run_spec((s, image_size)))
    elif backend == "process":
        import multiprocessing as mp

        ctx = mp.get_context("spawn")  # a fresh interpreter per worker: one env per worker, made inside it
        with ctx.Pool(workers, maxtasksperchild=8) as pool:
            for row in pool.imap_unordered(_run_spec, [(s, image_size) for s in specs]):
                on_row(row)
    elif backend == "ray":
        try:
            import ray
        except ImportError as err:
            raise RuntimeError("the ray backend needs the 'ray' extra: pip install 'dreamgrasp[ray]'") from err
        if not ray.is_initialized():
            address = os.environ.get("RAY_ADDRESS")  # joins an existing cluster when set
            local = {} if address else {"num_cpus": workers, "include_dashboard": False}
            ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, **local)
        remote = ray.remote(max_retries=3)(_run_spec)  # a task whose worker dies is retried: no episode is lost
        pending = [remote.remote((s, image_size)) for s in specs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            on_row(ray.get(done[0]))
    else:
        raise ValueError(f"unknown backend {backend!r}; known: serial, process, ray")


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def summarize(rows: list[dict]) -> list[dict]:
    """Success rate with a Wilson 95% interval, mean steps and planning time, per object count."""
    out = []
    for n in sorted({int(r["objects"]) for r in rows}):
        rs = [r for r in rows if int(r["objects"]) == n]
        k = sum(str(r["success"]) in ("True", "true", "1") for r in rs)
        lo, hi = wilson(k, len(rs))
        reasons: dict[str, int] = {}
        for r in rs:
            if str(r["success"]) not in ("True", "true", "1"):
                key = (r["reason"] or "unknown").split(":")[0]
                reasons[key] = reasons.get(key, 0) + 1
        out.append(
            {
                "objects": n,
                "episodes": len(rs),
                "successes": k,
                "success_rate": k / len(rs),
                "ci95_low": lo,
                "ci95_high": hi,
                "mean_steps": float(np.mean([float(r["steps"]) for r in rs])),
                "mean_plan_s_per_decision": float(np.mean([float(r["mean_plan_s"]) for r in rs])),
                "failure_reasons": reasons,
            }
        )
    return out
