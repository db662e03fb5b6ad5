"""The object library's acceptance check: can the oracle grasp each object alone in the shelf?

A real lab picks objects its gripper can hold. Here each instance stands alone in the declutter
shelf at seeded placements (the env's own sampler and settling, `reset(options={"objects": [name]})`);
the oracle's declutter planner must find an executable grasp (collision-free approach and retreat,
IK along the whole motion, wrist clear), and with `execute=True` the env must then carry the object
out without a collision. An object below the acceptance rate does not enter the library
(`dreamgrasp_env.objects.library.EXCLUDED`).
"""

from __future__ import annotations

import csv
import io
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from dreamgrasp_env.envs.hard import PoseDraw, pose_draws

ACCEPT_RATE = 0.95


@dataclass
class Trial:
    """One placement of one object."""

    name: str
    seed: int
    planned: bool
    executed: bool | None  # None when not executed
    reason: str
    seconds: float
    pose: str = ""  # the hard split's pose class ("" for the easy library: upright)
    funnel: str = ""  # the planner's candidates: sampled / collision-free / IK-feasible (of those checked)

    @property
    def ok(self) -> bool:
        return self.planned and self.executed is not False

    def as_dict(self) -> dict:
        return asdict(self) | {"ok": self.ok}


def check_object(
    name: str,
    seeds: list[int],
    execute: bool = False,
    env=None,
    agent=None,
    poses: list[PoseDraw] | None = None,
    pose_label: str = "",
) -> list[Trial]:
    """Trials of `name` at each seed's placement; pass `env`/`agent` to reuse them across objects. With
    `poses` (a hard-split env) the k-th seed stands the object in `poses[k % len(poses)]`
    (`reset(options={"pose": ...})`)."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401 - registers the envs
    from agents.registry import make_agent

    own_env = env is None
    env = env or gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32)
    own_agent = agent is None
    agent = agent or make_agent("oracle", env, seed=0)
    trials = []
    try:
        for k, seed in enumerate(seeds):
            t = time.perf_counter()
            pose = {"pose": poses[k % len(poses)]} if poses else {}
            obs, info = env.reset(seed=seed, options={"objects": [name], **pose})
            agent.seed = seed
            agent.decisions = []
            try:
                agent.reset(obs, info)
                planned, reason = bool(agent.sequence), agent.stop_reason
            except Exception as e:  # NoPlan and perception errors alike: not graspable here
                planned, reason = False, f"{type(e).__name__}: {e}"
            funnel = _funnel(agent.decisions[0]) if agent.decisions else ""
            executed = None
            if planned and execute:
                _, _, terminated, _, step_info = env.step(agent.act(obs, info))
                executed = bool(terminated and step_info.get("is_success"))
                reason = reason if executed else f"{step_info.get('reason')}: {step_info.get('detail', '')}"
            seconds = round(time.perf_counter() - t, 2)
            trials.append(Trial(name, seed, planned, executed, reason, seconds, pose_label, funnel))
    finally:
        if own_agent:
            agent.close()
        if own_env:
            env.close()
    return trials


def write_acceptance(out: Path, trials: list[Trial], per: dict, key: str, settings: dict, t0: float) -> list[str]:
    """The acceptance check's files in `out`, each written atomically: `trials.csv` (one row per trial) and
    `summary.json` (`settings`, the rate per row of `per` under `key`, the rows below ACCEPT_RATE, the overall rate
    and the seconds since `t0`); returns the rows below."""
    from agents.evaluation.run_folder import atomic_write, atomic_write_json

    rows = [t.as_dict() for t in trials]
    text = io.StringIO()
    w = csv.DictWriter(text, fieldnames=list(rows[0]))
    w.writeheader()
    w.writerows(rows)
    atomic_write(out / "trials.csv", text.getvalue())
    below = sorted(k for k, v in per.items() if v["rate"] < ACCEPT_RATE)
    summary = {**settings, "accept_rate": ACCEPT_RATE, key: per, "below": below, "overall": rate(trials)}
    atomic_write_json(out / "summary.json", summary | {"seconds": round(time.perf_counter() - t0, 1)})
    return below


def rate(trials: list[Trial]) -> float:
    return sum(t.ok for t in trials) / max(len(trials), 1)


def _funnel(d) -> str:
    """The first decision's candidates: sampled, then collision-free, then IK-feasible (of the IK plans made)."""
    return f"{d.candidates_sampled} sampled, {d.after_collision} free, {d.after_ik} IK ({d.ik_checks} checked)"


def pose_classes(library, name: str, tol: float = 0.006) -> list[tuple[str, list[PoseDraw]]]:
    """The hard split's poses of an instance (`envs.hard.pose_draws`), the lying ones grouped where they rest
    the object alike (height and footprint sides within `tol`: a box on either of its wide faces), labelled
    "lying h6.2 6.4x16.7" (the first's height, then its footprint's sides, cm)."""
    mesh = library.mesh(name)
    rests = library.lying_poses(name)
    out: dict[str, list[PoseDraw]] = {}
    signatures: dict[str, np.ndarray] = {}
    for draw in pose_draws(library, name):
        label = str(draw)
        if draw.kind == "lying":
            e = np.ptp(mesh.vertices @ rests[draw.index].T, axis=0)
            sig = np.r_[e[2], sorted(e[:2])]
            label = next((k for k, v in signatures.items() if np.all(np.abs(v - sig) <= tol)), None) or (
                "lying h{:.1f} {:.1f}x{:.1f}".format(*(sig * 100))
            )
            signatures.setdefault(label, sig)
        out.setdefault(label, []).append(draw)
    return list(out.items())
