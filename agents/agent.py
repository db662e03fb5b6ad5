"""The agent interface (`reset(obs, info)`, `act(obs) -> action`) and what each decision records."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field


@dataclass
class Decision:
    """One planning decision, saved with every rollout."""

    step: int
    planning_time: float
    candidates_sampled: int
    after_collision: int  # candidates left after the collision checks
    after_ik: int  # ... and after the IK checks
    ik_checks: int
    instance_id: int | None
    grasp: list[float] | None  # the action's grasp 7-vector
    place: list[float] | None = None  # the action's place 7-vector; None when the object is carried out
    note: str = ""
    extra: dict = field(default_factory=dict)
    sequences_sampled: int = 0  # MPC: action sequences sampled and scored for this decision

    def as_dict(self) -> dict:
        return asdict(self)


class NoPlan(RuntimeError):
    """The planner found no executable action; the rollout records why and ends the episode."""


class Agent:
    """Base class: a perception, a seed, the agent's own motion model; subclasses fill `decisions`."""

    name = "agent"

    def __init__(self, perception, seed: int = 0) -> None:
        self.perception = perception
        self.seed = seed
        self.motion = None  # AgentMotion, built at the first reset from the published shelf
        self.decisions: list[Decision] = []

    def _motion_for(self, shelf):
        from agents.motion import AgentMotion

        if self.motion is None:
            self.motion = AgentMotion(shelf)
        return self.motion

    def reset(self, obs: dict, info: dict) -> None:
        raise NotImplementedError

    def act(self, obs: dict, info: dict | None = None) -> dict:
        raise NotImplementedError

    def close(self) -> None:
        if self.motion is not None:
            self.motion.close()
            self.motion = None
