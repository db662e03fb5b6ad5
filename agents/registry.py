"""Agents by command-line name: `oracle`, the paper's baselines and DreamGrasp, or `recon:<preset>`.

The Zero123* and DreamGrasp agents use the built-in prior and the CPU-fast presets: no weights needed.
"""

from __future__ import annotations

from agents.agent import Agent
from agents.perception import OraclePerception, Perception, ReconPerception

# Command-line agent -> recon preset ("recon:<preset>" names any preset shipped with recon, or a YAML path).
AGENT_PRESETS = {"cgc": "cgc", "zero123star": "zero123star_builtin_fast", "dreamgrasp": "dreamgrasp_builtin_fast"}
AGENTS = ("oracle", *AGENT_PRESETS)
RECON_PREFIX = "recon:"


def check_agent_name(name: str) -> None:
    """Refuse an unknown agent name (with the list), before any episode starts."""
    if name in AGENTS:
        return
    if name.startswith(RECON_PREFIX):
        from recon import available_presets

        if name[len(RECON_PREFIX) :] in available_presets():
            return
        raise ValueError(
            f"unknown recon preset {name[len(RECON_PREFIX) :]!r}; available: {', '.join(available_presets())}"
        )
    raise ValueError(f"unknown agent {name!r}; known: {', '.join(AGENTS)}, {RECON_PREFIX}<preset>")


def preset_of(name: str) -> str:
    """The recon preset behind a reconstruction-based agent name."""
    return AGENT_PRESETS.get(name, name[len(RECON_PREFIX) :] if name.startswith(RECON_PREFIX) else name)


def make_perception(name: str, env) -> Perception:
    check_agent_name(name)
    if name == "oracle":
        return OraclePerception(env)
    return ReconPerception(preset_of(name))


def checks_target_vs_obstacles(name: str) -> bool:
    """The paper's setting: the oracle and methods with the refinement stage check the carried target
    against the other objects; the baselines (no refinement, noisy instances) do not."""
    if name == "oracle":
        return True
    from recon import load_preset

    return load_preset(preset_of(name)).refine.iterations > 0


def make_agent(name: str, env, seed: int) -> Agent:
    """An agent by command-line name, for the env's task.

    Baselines without a refinement stage plan without target-vs-obstacle checks (the paper's setting:
    their noisy instances collide falsely); the oracle and DreamGrasp check them. The setting is in
    the agent's `config` and in every decision log.
    """
    from agents.planners.common import PlannerConfig
    from agents.planners.declutter import DeclutterAgent
    from agents.planners.retrieval import RetrievalAgent, RetrievalConfig

    perception = make_perception(name, env)
    planner = PlannerConfig(check_target_vs_obstacles=checks_target_vs_obstacles(name))
    if env.unwrapped.task_name == "declutter":
        return DeclutterAgent(perception, planner, seed=seed)
    return RetrievalAgent(perception, RetrievalConfig(planner=planner), seed=seed)
