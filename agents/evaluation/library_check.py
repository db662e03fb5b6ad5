"""The object library's acceptance check: can the oracle grasp each object alone in the shelf?

A real lab picks objects its gripper can hold. Here each instance stands alone in the declutter
shelf at seeded placements (the env's own sampler and settling, `reset(options={"objects": [name]})`);
the oracle's declutter planner must find an executable grasp (collision-free approach and retreat,
IK along the whole motion, wrist clear), and with `execute=True` the env must then carry the object
out without a collision. An object below the acceptance rate does not enter the library
(`dreamgrasp_env.objects.library.EXCLUDED`).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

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

    @property
    def ok(self) -> bool:
        return self.planned and self.executed is not False

    def as_dict(self) -> dict:
        return asdict(self) | {"ok": self.ok}


def check_object(name: str, seeds: list[int], execute: bool = False, env=None, agent=None) -> list[Trial]:
    """Trials of `name` at each seed's placement; pass `env`/`agent` to reuse them across objects."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401 - registers the envs
    from agents.registry import make_agent

    own_env = env is None
    env = env or gym.make("DreamGrasp/ShelfDeclutter-v1", num_objects=1, image_size=32)
    own_agent = agent is None
    agent = agent or make_agent("oracle", env, seed=0)
    trials = []
    try:
        for seed in seeds:
            t = time.perf_counter()
            obs, info = env.reset(seed=seed, options={"objects": [name]})
            agent.seed = seed
            try:
                agent.reset(obs, info)
                planned, reason = bool(agent.sequence), agent.stop_reason
            except Exception as e:  # NoPlan and perception errors alike: not graspable here
                planned, reason = False, f"{type(e).__name__}: {e}"
            executed = None
            if planned and execute:
                _, _, terminated, _, step_info = env.step(agent.act(obs, info))
                executed = bool(terminated and step_info.get("is_success"))
                reason = reason if executed else f"{step_info.get('reason')}: {step_info.get('detail', '')}"
            trials.append(Trial(name, seed, planned, executed, reason, round(time.perf_counter() - t, 2)))
    finally:
        if own_agent:
            agent.close()
        if own_env:
            env.close()
    return trials


def rate(trials: list[Trial]) -> float:
    return sum(t.ok for t in trials) / max(len(trials), 1)
