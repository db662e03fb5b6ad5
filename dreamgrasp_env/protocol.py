"""The declared types of the env's hand-offs: the action's mode and the step outcome's reason.

Light on purpose (no simulator imports), so agents and users can import them from `dreamgrasp_env`.
"""

from __future__ import annotations

from enum import IntEnum, StrEnum


class ActionMode(IntEnum):
    """What happens to the grasped object in a `TargetRetrieval-v1` action (its `mode` key)."""

    PLACE = 0  # put it down at `place`
    CARRY_OUT = 1  # carry it out of the shelf to the bin beside the robot; `place` is ignored


class StepReason(StrEnum):
    """Why a step failed; `info["reason"]` shows the value (None on a clean step)."""

    UNREACHABLE = "unreachable"  # a pose out of reach, or no IK solution along its straight segments
    EMPTY_GRASP = "empty_grasp"  # the fingers closed on nothing
    COLLISION = "collision"  # the robot or the carried object touched something it must not
    DROPPED = "dropped"  # the object slipped out of the gripper during the carry
    INVALID_ACTION = "invalid_action"  # a quaternion far from unit norm
