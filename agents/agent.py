"""The agent interface (`reset(obs, info)`, `act(obs) -> action`) and what each decision records."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from enum import StrEnum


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


class NoPlanStage(StrEnum):
    """Where a planner gave up; the values are the failure table's rows (and begin the sentence for people)."""

    NO_GRASP = "no executable grasp"
    NO_OBSTACLE_MOVE = "no executable pick-and-place for any obstacle"
    NO_TARGET_TRAJECTORY = "no IK-feasible grasp trajectory for the target"
    TARGET_LOST = "perception lost the target"
    TARGET_GONE = "the target is no longer perceived"
    NO_INSTANCES = "perception returned no instances"
    SEQUENCE_DONE = "the planned sequence is done"
    STEP_FAILED = "the last step failed"  # and re-planning did not help, `max_replans` times


@dataclass(frozen=True)
class Lost:
    """An instance perception lost, as a stop reason carries it: its id, the kind of loss ("flat", "empty mesh")
    and the words for people."""

    instance_id: int
    kind: str
    reason: str = ""


class NoPlan(RuntimeError):
    """The planner found no executable action; the rollout records why and ends the episode.

    `stage` is a `NoPlanStage` (an agent of yours may pass its own words instead: they become the stage),
    `detail` the rest of the sentence (" for 3 (beer bottle)"), `lost` what perception lost. `str(err)` is
    the sentence for people, made from the fields.
    """

    def __init__(self, stage: NoPlanStage | str, detail: str = "", lost: Iterable[Lost] = ()) -> None:
        self.stage = stage if isinstance(stage, NoPlanStage) else _stage_of(stage)
        self.detail = detail
        self.lost = tuple(lost)
        note = "; perception lost " + ", ".join(f"{x.instance_id} ({x.reason or x.kind})" for x in self.lost)
        super().__init__(f"{self.stage}{detail}" + (note if self.lost else ""))

    @property
    def lost_kinds(self) -> list[str]:
        """The kinds of loss, sorted and unique (a failure table's words)."""
        return sorted({x.kind for x in self.lost})


def _stage_of(words: str) -> NoPlanStage | str:
    """A stage given in words: the enum member when the words are one, else the words themselves."""
    try:
        return NoPlanStage(words)
    except ValueError:
        return words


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
