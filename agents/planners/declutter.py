"""One-shot sequential declutter (Appendix D): the whole pick sequence planned from one perception.

Candidate grasps for every instance; keep those whose approach and lifted retreat (object hull
attached) are collision-free in the current predicted scene and that the arm can execute with its
wrist clear of the other objects; pick
one at random (seeded); remove that instance from the predicted scene; repeat.
"""

from __future__ import annotations

import time

import numpy as np

from agents.agent import Agent, Decision, NoPlan, NoPlanStage
from agents.collision import Body
from agents.grasps import Grasp
from agents.motion import AgentMotion
from agents.perception import Perception, SceneEstimate
from agents.planners.common import (
    PlannerConfig,
    arm_clear,
    candidate_grasps,
    carry_clear,
    check,
    lost_of,
    perceive_checked,
    world_of,
)
from dreamgrasp_env.sim.shelf import ShelfGeometry


def plan_declutter(
    scene: SceneEstimate,
    shelf: ShelfGeometry,
    motion: AgentMotion,
    rng: np.random.Generator,
    cfg: PlannerConfig,
) -> tuple[list[Grasp], list[Decision], NoPlan | None]:
    """The pick sequence, one Decision per pick, and why it stopped early (None when complete)."""
    t0 = time.perf_counter()
    cands = candidate_grasps(scene, rng, cfg.grasp, shelf, cfg.check_target_vs_obstacles)
    # IK and the carry past the shelf depend on the shelf only, so they carry over between picks:
    # id(grasp) -> (joint paths, wrist link poses along them), or None where infeasible.
    plans: dict[int, tuple[list, list] | None] = {}
    # What each grasp's approach and retreat touch, checked once in the full scene: a pick only takes
    # an obstacle away, so later a grasp is free when everything it touched has been picked.
    touched: dict[int, set[Body]] = {}
    sequence, decisions = [], []
    remaining = scene
    gone: set[Body] = set()
    while remaining.instances:
        t = time.perf_counter()
        world = world_of(remaining, shelf)
        for i in remaining.instances:
            for g in cands.get(i, []):
                if id(g) not in touched:
                    touched[id(g)] = check(world, remaining, g, attach_hull=cfg.check_target_vs_obstacles).hits
        free = [g for i in remaining.instances for g in cands.get(i, []) if touched[id(g)] <= gone]
        order = rng.permutation(len(free))
        chosen, checked, before = None, 0, motion.ik_checks
        for k in order:
            g = free[int(k)]
            key = id(g)
            if key not in plans:
                if checked >= cfg.max_ik_checks:
                    break
                checked += 1
                paths = motion.grasp_paths(g.pose)
                ok = paths is not None and carry_clear(world, remaining, g, motion, paths)
                plans[key] = (paths, motion.arm_link_poses(paths)) if ok else None
            # The wrist against the objects still there: a blocker removed earlier frees it.
            if plans[key] is not None and arm_clear(world, g, plans[key][1]):
                chosen = g
                break
        decisions.append(
            Decision(
                step=len(sequence),
                planning_time=time.perf_counter() - t + (t - t0 if not sequence else 0.0),
                candidates_sampled=sum(len(cands.get(i, [])) for i in remaining.instances),
                after_collision=len(free),
                after_ik=sum(1 for g in free if plans.get(id(g)) is not None),
                ik_checks=motion.ik_checks - before,
                instance_id=None if chosen is None else chosen.instance_id,
                grasp=None if chosen is None else chosen.action().round(5).tolist(),
                note="" if chosen else "no collision-free, IK-feasible grasp left",
                extra={}
                if chosen is None
                else {"motion_s": round(motion.trajectory(plans[id(chosen)][0]).duration, 2)},  # ruckig-timed
            )
        )
        if chosen is None:
            left = ", ".join(f"{i} ({remaining.instances[i].label})" for i in sorted(remaining.instances))
            return sequence, decisions, NoPlan(NoPlanStage.NO_GRASP, f" for {left}")
        sequence.append(chosen)
        gone.add(Body.object(chosen.instance_id))
        remaining = remaining.without(chosen.instance_id)
    return sequence, decisions, None


class DeclutterAgent(Agent):
    """Plans the whole sequence at reset from one perception, then executes it step by step.

    A step that did not go as planned (the fingers closed on air, the object slipped out, the pose
    was unreachable: `info["reason"]`) leaves that object in the shelf; the agent then perceives
    again and re-plans the rest, up to `max_replans` times, rather than counting it as removed.
    """

    name = "declutter"
    max_replans = 2

    def __init__(self, perception: Perception, config: PlannerConfig | None = None, seed: int = 0) -> None:
        super().__init__(perception, seed)
        self.config = config or PlannerConfig()
        self.sequence: list[Grasp] = []
        self.stop: NoPlan | None = None  # why the planned sequence ends early (None: it clears the shelf)
        self.replans = 0

    def reset(self, obs: dict, info: dict) -> None:
        self.shelf = ShelfGeometry.from_dict(info["shelf"])
        self._motion_for(self.shelf)
        self.rng = np.random.default_rng(self.seed)
        self.decisions = []
        self.replans = 0
        self._plan(obs, info)

    def _plan(self, obs: dict, info: dict) -> None:
        scene = perceive_checked(self.perception, obs, info)
        if not scene.instances:
            raise NoPlan(NoPlanStage.NO_INSTANCES, lost=lost_of(scene))
        done = list(self.decisions)
        self.sequence, decisions, self.stop = plan_declutter(scene, self.shelf, self.motion, self.rng, self.config)
        for d in decisions:  # number them after the decisions already executed
            d.step += len(done)
        self.decisions = done + decisions
        if scene.lost_instances:  # they stay in the shelf: the sequence cannot clear it
            stage, detail = (self.stop.stage, self.stop.detail) if self.stop else (NoPlanStage.SEQUENCE_DONE, "")
            self.stop = NoPlan(stage, detail, lost_of(scene))
        self._next = 0

    @property
    def stop_reason(self) -> str:
        """Why the planned sequence ends early, in words ('' when it clears the shelf)."""
        return str(self.stop) if self.stop else ""

    def act(self, obs: dict, info: dict | None = None) -> dict:
        reason = (info or {}).get("reason")
        if self._next > 0 and reason is not None and reason != "collision":
            if self.replans >= self.max_replans:
                raise NoPlan(NoPlanStage.STEP_FAILED, f" ({reason}) after {self.replans} re-plans")
            self.replans += 1
            first_new = len(self.decisions)
            self._plan(obs, info)
            if len(self.decisions) > first_new:
                self.decisions[first_new].note += f"re-planned from a new perception after a failed step ({reason})"
        if self._next >= len(self.sequence):
            stop = self.stop or NoPlan(NoPlanStage.SEQUENCE_DONE)
            raise NoPlan(stop.stage, stop.detail, stop.lost)
        g = self.sequence[self._next]
        self._next += 1
        return {"grasp": g.action().astype(np.float32)}  # declutter always carries the object out
