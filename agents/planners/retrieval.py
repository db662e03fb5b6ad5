"""Target retrieval by sampling-based MPC over pick-and-place (Appendix D).

Graspability of the target = max over its IK-feasible grasp trajectories P of -C(P), where C(P)
counts the obstacles and shelf parts P touches. Each decision samples sequences of obstacle
pick-and-place actions (collision-free, IK-feasible grasps; placements on a grid of free spots on
the side table), predicts each by moving the obstacle's hull, scores it by the target's
graspability afterwards, and executes the first action of the best. As soon as some target
trajectory is collision-free, the target is grasped and carried out.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from agents.agent import Agent, Decision, NoPlan
from agents.grasps import Grasp, GraspConfig
from agents.perception import Perception, SceneEstimate
from agents.planners.common import PlannerConfig, candidate_grasps, carry_clear, check, world_of
from dreamgrasp_env.sim.shelf import ShelfGeometry
from dreamgrasp_env.utils.transforms import matrix_to_pose

PLACE_DROP = 0.008  # release this far above the surface


@dataclass
class RetrievalConfig:
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    horizon: int = 2
    samples: int = 8
    target_trajectories: int = 8  # IK-feasible target grasps kept as the set P
    obstacle_grasp: GraspConfig = field(default_factory=GraspConfig)
    slots_x: tuple[float, ...] = (-0.09, 0.0, 0.09)  # placement grid on the side table, offsets from its centre
    slots_y: tuple[float, ...] = (0.06, -0.06)

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.samples < 1:
            raise ValueError("horizon and samples must be at least 1")


@dataclass
class PickPlace:
    grasp: Grasp
    place: np.ndarray  # [4,4] gripper pose at release
    move: np.ndarray  # [4,4] world transform of the object (prediction)
    slot: int


def _rz(yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


class RetrievalAgent(Agent):
    """MPC retrieval; re-perceives and re-plans at every step."""

    name = "retrieval"

    def __init__(self, perception: Perception, config: RetrievalConfig | None = None, seed: int = 0) -> None:
        super().__init__(perception, seed)
        self.config = config or RetrievalConfig()

    # ------------------------------------------------------------------ setup
    def reset(self, obs: dict, info: dict) -> None:
        if "target" not in info:
            raise ValueError("RetrievalAgent needs info['target'] (a TargetRetrieval env)")
        self.shelf = ShelfGeometry.from_dict(info["shelf"])
        self._motion_for(self.shelf)
        self.info = info
        self.target = int(info["target"]["id"])
        self.rng = np.random.default_rng(self.seed)
        self.decisions = []
        self.used_slots: set[int] = set()
        table = info["shelf"]["side_table"]
        c, h = np.array(table["center"]), np.array(table["half_extents"])
        self.slots = [
            np.array([c[0] + dx, c[1] + dy, c[2] + h[2]]) for dx in self.config.slots_x for dy in self.config.slots_y
        ]
        scene = self.perception.perceive(obs, info)
        if self.target not in scene.instances:
            raise NoPlan(f"perception lost the target (instance {self.target})")
        t = time.perf_counter()
        cands = candidate_grasps(
            SceneEstimate({self.target: scene.instances[self.target]}, scene.source),
            self.rng,
            self.config.planner.grasp,
        )[self.target]
        self.target_set: list[Grasp] = []
        for g in cands:  # best first; IK depends on the shelf only, so this set is fixed
            if len(self.target_set) >= self.config.target_trajectories or self.motion.ik_checks > 80:
                break
            if self.motion.grasp_paths(g.pose) is not None:
                self.target_set.append(g)
        # Obstacle grasps once: an obstacle that is moved leaves the shelf, the others stay where they are.
        others = scene.without(self.target)
        self.obstacle_grasps = candidate_grasps(others, self.rng, self.config.obstacle_grasp)
        self.ik_cache: dict[int, bool] = {}
        self.setup_time = time.perf_counter() - t
        if not self.target_set:
            raise NoPlan("no IK-feasible grasp trajectory for the target even in an empty shelf")

    # ------------------------------------------------------------------ model
    def graspability(self, scene: SceneEstimate) -> tuple[int, Grasp]:
        """max_P -C(P) over the target set, and the trajectory achieving it."""
        world = world_of(scene, self.shelf)
        attach = self.config.planner.check_target_vs_obstacles
        best = (10**6, 0)
        for k, g in enumerate(self.target_set):
            cost = check(world, scene, g, attach_hull=attach).cost
            if cost < best[0]:
                best = (cost, k)
            if cost == 0:
                break
        return -best[0], self.target_set[best[1]]

    def _place_for(self, scene: SceneEstimate, grasp: Grasp, slot: int) -> PickPlace:
        """Move the object onto a side-table slot, turned about its axis so the gripper points away from the base."""
        mesh = scene.instances[grasp.instance_id].mesh
        lo, hi = mesh.bounds
        base = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        spot = self.slots[slot]
        z = grasp.pose[:3, 2]
        dyaw = np.arctan2(spot[1], spot[0]) - np.arctan2(z[1], z[0])
        to_origin, to_spot = np.eye(4), np.eye(4)
        to_origin[:3, 3] = -base
        to_spot[:3, 3] = spot + np.array([0.0, 0.0, PLACE_DROP])
        move = to_spot @ _rz(dyaw) @ to_origin
        return PickPlace(grasp, move @ grasp.pose, move, slot)

    def _obstacle_actions(self, scene: SceneEstimate, budget: list[int]) -> dict[int, list[PickPlace]]:
        """Per obstacle, a few executable pick-and-place actions in the current scene."""
        world = world_of(scene, self.shelf)
        cands = {j: g for j, g in self.obstacle_grasps.items() if j in scene.instances}
        free_slots = [s for s in range(len(self.slots)) if s not in self.used_slots]
        out: dict[int, list[PickPlace]] = {}
        per_obstacle = max(budget[0] // max(len(cands), 1), 3)
        for j, grasps in cands.items():
            free = [g for g in grasps if check(world, scene, g).cost == 0]
            acts, spent = [], 0
            for g in free:
                if spent >= per_obstacle or len(acts) >= 2 or not free_slots:
                    break
                if id(g) not in self.ik_cache:
                    spent += 1
                    paths = self.motion.grasp_paths(g.pose)
                    self.ik_cache[id(g)] = paths is not None and carry_clear(
                        world, scene, g, self.motion.carry_poses(paths)
                    )
                if not self.ik_cache[id(g)]:
                    continue
                for s in free_slots[:2]:
                    pp = self._place_for(scene, g, s)
                    if self.motion.place_paths(pp.place) is not None:
                        acts.append(pp)
                        break
            if acts:
                out[j] = acts
        return out

    # ------------------------------------------------------------------ decide
    def act(self, obs: dict, info: dict | None = None) -> dict:
        t = time.perf_counter()
        ik0 = self.motion.ik_checks
        scene = self.perception.perceive(obs, info or self.info)
        if self.target not in scene.instances:
            raise NoPlan("the target is no longer perceived")
        score, best_target = self.graspability(scene)
        if score == 0:  # carry the target out to the bin: a place position of zeros says so
            pp = PickPlace(best_target, np.eye(4), np.eye(4), -1)
            pp.place[:3, 3] = 0.0
            return self._record(t, ik0, pp, note="target graspable: retrieving it", score=score, sequences=0)
        budget = [self.config.planner.max_ik_checks]
        actions = self._obstacle_actions(scene, budget)
        if not actions:
            raise NoPlan("no executable pick-and-place for any obstacle, and the target is blocked")
        flat = [a for acts in actions.values() for a in acts]
        best = None
        for _ in range(self.config.samples):
            first = flat[int(self.rng.integers(len(flat)))]
            seq = [first]
            predicted = scene.moved(first.grasp.instance_id, first.move)
            moved = {first.grasp.instance_id}
            for _ in range(self.config.horizon - 1):
                if self.graspability(predicted)[0] == 0:
                    break
                rest = [a for a in flat if a.grasp.instance_id not in moved]
                if not rest:
                    break
                nxt = rest[int(self.rng.integers(len(rest)))]
                seq.append(nxt)
                predicted = predicted.moved(nxt.grasp.instance_id, nxt.move)
                moved.add(nxt.grasp.instance_id)
            value = self.graspability(predicted)[0] - 0.01 * len(seq)
            if best is None or value > best[0]:
                best = (value, seq)
        value, seq = best
        self.used_slots.add(seq[0].slot)
        return self._record(
            t,
            ik0,
            seq[0],
            note=f"obstacle move, predicted graspability {value:+.2f}",
            score=score,
            sequences=self.config.samples,
        )

    def _record(self, t: float, ik0: int, pp: PickPlace, note: str, score: int, sequences: int) -> dict:
        grasp = pp.grasp.action()
        p, q = matrix_to_pose(pp.place)
        self.decisions.append(
            Decision(
                step=len(self.decisions),
                planning_time=time.perf_counter() - t + (self.setup_time if not self.decisions else 0.0),
                candidates_sampled=len(self.target_set),
                after_collision=sequences,
                after_ik=len(self.target_set),
                ik_checks=self.motion.ik_checks - ik0,
                instance_id=pp.grasp.instance_id,
                grasp=grasp.round(5).tolist(),
                place=np.r_[p, q].round(5).tolist(),
                note=note,
                extra={"graspability": score},
            )
        )
        return {"grasp": grasp.astype(np.float32), "place": np.r_[p, q].astype(np.float32)}
