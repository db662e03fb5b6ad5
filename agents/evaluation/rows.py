"""The episode row's schema: its columns, the failure kinds, and the outcome columns of a clean episode.

A leaf module, so that the episode loop (`episode.py`), the rows on disk (`results.py`) and the statistics
(`stats.py`) share one list of columns without importing each other.
"""

from __future__ import annotations

from enum import StrEnum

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
    "failure",
    "decision_s",
    # the outcome as data (the `reason` sentence is made from these, never parsed back):
    "stage",  # no plan: where the planner gave up (a NoPlanStage value, or a user agent's own words)
    "phase",  # collision: the primitive's phase when it stopped
    "pairs",  # collision: JSON list of [body, body, phase of the contact]; bodies without instance ids
    "lost",  # no plan: JSON list of the kinds of loss of what perception lost ("flat", "empty mesh")
    "error_type",  # error: the exception's type name
    "last_step",  # the last step's reason (a StepReason value; "" when it ran clean)
    # retrieval: the instance the agent took for the target was the true one (scored with the simulator's truth
    # after the episode: "True"/"False"; "" where not scored: declutter, or an agent that exposes no target_mask)
    "target_resolved",
]
LATER_FIELDS = ("target_resolved",)  # absent from rows written before them: read as ""

TIMING_FIELDS = ("planning_s", "mean_plan_s", "execution_s", "sim_s", "decision_s")
OUTCOME_FIELDS = ("stage", "phase", "pairs", "lost", "error_type", "last_step")
JSON_FIELDS = ("decision_s", "pairs", "lost")  # cells holding a JSON list


class Failure(StrEnum):
    """Why an episode failed, one word per kind; the row's `reason` holds the detail."""

    COLLISION = "collision"
    NO_PLAN = "no plan"
    STEP_LIMIT = "step limit"
    TIME_LIMIT = "time limit"
    ERROR = "error"
    WRONG_TARGET = "wrong target"  # retrieval: the agent carried out another object, taking it for the target
    UNKNOWN = "unknown"


def clean_outcome() -> dict:
    """The outcome columns of an episode that did not fail."""
    return {"stage": "", "phase": "", "pairs": "[]", "lost": "[]", "error_type": "", "last_step": ""}


def counted(n: int | str, noun: str) -> str:
    """ "1 object", "4 objects": a count with its noun, as messages and tables print it."""
    return f"{n} {noun}" if int(n) == 1 else f"{n} {noun}s"
