"""Agents for the shelf envs: perception -> planner -> pick-and-place actions, and their evaluation.

The public surface, imported lazily (so `dreamgrasp --help` does not load PyBullet or torch):

    from agents import make_agent, run_episode, EpisodeSpec, SceneEstimate, OraclePerception

- the agent interface: `Agent` (`reset(obs, info)`, `act(obs, info) -> action`), `Decision`, `NoPlan` (with its
  `NoPlanStage` and the `Lost` instances it carries)
- agents by name: `make_agent(name, env, seed, recon=None, target_by=None, clip_weights=None)`, `AgentSpec`,
  `AGENTS`, `check_agent_name`
- perception: `SceneEstimate`, `InstanceEstimate`, `OraclePerception`, `ReconPerception`, `recon_input`
- planners: `DeclutterAgent`, `RetrievalAgent`, `PlannerConfig`, `RetrievalConfig`
- evaluation: `EpisodeSpec`, `run_episode`, `run_specs`, `EvalSettings`, `run_eval`, `summarize`, `wilson`
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "Agent": "agents.agent",
    "Decision": "agents.agent",
    "Lost": "agents.agent",
    "NoPlan": "agents.agent",
    "NoPlanStage": "agents.agent",
    "AGENTS": "agents.registry",
    "AgentSpec": "agents.registry",
    "check_agent_name": "agents.registry",
    "make_agent": "agents.registry",
    "InstanceEstimate": "agents.perception",
    "OraclePerception": "agents.perception",
    "ReconPerception": "agents.perception",
    "SceneEstimate": "agents.perception",
    "recon_input": "agents.perception",
    "DeclutterAgent": "agents.planners.declutter",
    "RetrievalAgent": "agents.planners.retrieval",
    "PlannerConfig": "agents.planners.common",
    "RetrievalConfig": "agents.planners.retrieval",
    "EpisodeSpec": "agents.evaluation",
    "EvalSettings": "agents.evaluation",
    "run_episode": "agents.evaluation",
    "run_eval": "agents.evaluation",
    "run_specs": "agents.evaluation",
    "summarize": "agents.evaluation",
    "wilson": "agents.evaluation",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module 'agents' has no attribute {name!r}")
    return getattr(importlib.import_module(_EXPORTS[name]), name)


def __dir__() -> list[str]:
    return __all__
