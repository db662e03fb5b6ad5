"""Joint-space paths around the shelf for the free moves (OMPL's RRTConnect), when the straight one is blocked.

The primitive's free move goes from home to a stage pose outside the shelf. The straight joint
interpolation between them can sweep the arm through a board or a side wall although both ends are
clear; then OMPL (`ompl` on the package index) searches the 7-D joint box of the Panda for a path
whose configurations keep `DETOUR_CLEARANCE` from the known boxes (`PandaKinematics.in_collision`;
near its two ends only `ARM_CLEARANCE`), the path is shortened (OMPL's simplifier), and every segment
of the result is checked again at `CHECK_STEP`, as `joint_path_clear` checks a straight move. The
agents and the env plan with the same planner, so their checks and the executed motion agree.

Every query reseeds OMPL's seed generator with `OMPL_SEED` (`_ompl`), so a query's path depends on the query
alone, not on what the process planned before: an episode gives the same rows whichever worker runs it and
after whichever episodes (seeding once per process made declutter-2-dev seed 6 differ between two runs).
OMPL logs an error when the seed changes after sampling began; that warning is about the old sequence not
continuing, which is the point here, so it is silenced for the call.
"""

from __future__ import annotations

import numpy as np

OMPL_SEED = 1
TIME_LIMIT_S = 1.0  # per query; the planner answers in milliseconds where a path exists
CHECK_STEP = 0.05  # rad, as joint_path_clear
# OMPL's shortened paths run along the clearance boundary, where the arm's tracking error on a fast move
# reaches the board: at ARM_CLEARANCE (1 cm) one of about 150 executed detours touched it (link6 against
# the board, declutter-6 seed 1002), so detours keep this much more room.
DETOUR_CLEARANCE = 0.025


def _ompl():
    """OMPL's modules, with the seed generator reset to `OMPL_SEED`: the samplers and the path simplifier
    that the next query creates draw their seeds from it."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(OMPL_SEED)
    ou.setLogLevel(ou.LogLevel.LOG_WARN)
    return ob, og


def free_path(kin, q_from: np.ndarray, q_to: np.ndarray, time_limit: float = TIME_LIMIT_S) -> list[np.ndarray] | None:
    """Waypoints after `q_from` up to and including `q_to` (7 joints each) of a clear joint path, or None.

    `kin` is a `PandaKinematics` (joint limits, `in_collision`, `joint_path_clear`). The straight path is
    returned as [q_to] when it is clear; None when either end is not clear or OMPL finds no path in time.
    The detour's inner waypoints and segments keep `DETOUR_CLEARANCE` (its ends only `ARM_CLEARANCE`:
    the stage pose sits close to the shelf by design).
    """
    q_from, q_to = np.asarray(q_from, dtype=float), np.asarray(q_to, dtype=float)
    if kin.in_collision(q_from) or kin.in_collision(q_to):
        return None
    if kin.joint_path_clear(q_from, q_to, step=CHECK_STEP):
        return [q_to]
    roomy = _roomy(kin, q_from, q_to)
    ob, og = _ompl()
    space = ob.RealVectorStateSpace(7)
    bounds = ob.RealVectorBounds(7)
    for j in range(7):
        bounds.setLow(j, float(kin.lower[j]))
        bounds.setHigh(j, float(kin.upper[j]))
    space.setBounds(bounds)
    setup = og.SimpleSetup(space)
    setup.setStateValidityChecker(lambda s: roomy(np.array([s[j] for j in range(7)])))
    info = setup.getSpaceInformation()
    info.setStateValidityCheckingResolution(CHECK_STEP / max(space.getMaximumExtent(), 1e-9))
    start, goal = space.allocState(), space.allocState()
    for j in range(7):
        start[j], goal[j] = float(q_from[j]), float(q_to[j])
    setup.setStartAndGoalStates(start, goal)
    setup.setPlanner(og.RRTConnect(info))
    try:
        if not setup.solve(time_limit) or not setup.haveExactSolutionPath():
            return None
        setup.simplifySolution()
        path = setup.getSolutionPath()
        qs = [np.array([path.getState(i)[j] for j in range(7)]) for i in range(path.getStateCount())]
    finally:
        setup.clear()
    qs[0], qs[-1] = q_from, q_to
    for a, b in zip(qs[:-1], qs[1:], strict=True):
        n = max(int(np.ceil(np.max(np.abs(b - a)) / CHECK_STEP)), 1)
        if not all(roomy(a + (b - a) * i / n) for i in range(n + 1)):
            return None
    return qs[1:]


def _roomy(kin, q_from: np.ndarray, q_to: np.ndarray):
    """Validity of a detour configuration: `DETOUR_CLEARANCE` from the boxes, except near the two ends,
    where the arm needs only the clearance it already has there."""
    from dreamgrasp_env.sim.kinematics import ARM_CLEARANCE

    def ok(q: np.ndarray) -> bool:
        near_end = min(np.max(np.abs(q - q_from)), np.max(np.abs(q - q_to))) < 0.15
        return not kin.in_collision(q, margin=ARM_CLEARANCE if near_end else DETOUR_CLEARANCE)

    return ok
