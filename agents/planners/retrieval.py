"""Target retrieval by sampling-based MPC over pick-and-place (Appendix D).

Graspability of the target = max over its IK-feasible grasp trajectories P of -C(P), where C(P)
counts the obstacles and shelf parts P touches. Each decision samples sequences of obstacle
pick-and-place actions (collision-free, IK-feasible grasps; placements on free spots inside the
shelf, out of the target's approach corridor, or on a grid on the side table), predicts each by
moving the obstacle's hull, scores it by the target's
graspability afterwards, and executes the first action of the best. As soon as some target
trajectory is collision-free, the target is grasped and carried out.

The paper uses "only a single recognition step": with `replan="predict"` (the default) the agent
perceives once, at reset, and afterwards plans on its own prediction (each executed pick-and-place
moves that obstacle's hull where the place put it: object permanence). It perceives again only
when the env's step contradicts the prediction (the step failed, or the gripper took another
object). `replan="perceive"` perceives before every decision.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from agents.agent import Agent, Decision, NoPlan, NoPlanStage
from agents.collision import Body
from agents.grasps import Grasp, GraspConfig
from agents.perception import Perception, SceneEstimate
from agents.perception.consistency import contradicted, inside_fractions
from agents.perception.target import (
    TARGET_BY,
    TargetUnresolved,
    default_target_by,
    make_resolver,
    segmented_views,
)
from agents.planners.common import (
    PlannerConfig,
    arm_clear,
    candidate_grasps,
    carry_clear,
    carry_hits,
    check,
    lost_of,
    perceive_checked,
    place_check,
    world_of,
)
from dreamgrasp_env import ActionMode
from dreamgrasp_env.sim.shelf import ShelfGeometry
from dreamgrasp_env.utils.transforms import pose_to_vector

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
    place_region: str = "both"  # "shelf" (free spots inside, same hand orientation), "side_table" or "both"
    shelf_spot_spacing: float = 0.04  # grid of candidate spots inside the shelf
    shelf_spot_clearance: float = 0.015  # footprint gap to other objects and the walls
    shelf_spots_tried: int = 4  # per obstacle grasp, the spots nearest the obstacle first
    shelf_wall_margin: float = 0.06  # footprint to side wall: the hand is 0.21 m wide (as the scene sampler keeps)
    replan: str = "predict"  # "predict": one recognition, then the predicted scene; "perceive": every step
    # World yaws of the hand's approach at a side-table place, tried in order. The hand pointing away from the
    # base (the old choice, about -63 degrees) planned at 1 of 40 (spot, height) pairs on the table; in a scan
    # of 15 yaws at 4 spots and 2 heights, 0 and -30 degrees planned at all 8 and -105 at 6.
    table_yaws_deg: tuple[float, ...] = (0.0, -30.0, -100.0)
    # How the env's prompt (info["target"]) becomes an instance (agents.perception.target): "id" (the simulator's,
    # obs_mode="rgb+masks" only), "point" (the pixel's instance), "text" (colour, class, place) or "clip" (the
    # text against the instances' crops, with the CLIP in the local folder clip_weights). None: "id" where the
    # observation has masks, else "point".
    target_by: str | None = None
    clip_weights: str | None = None

    def __post_init__(self) -> None:
        if self.horizon < 1 or self.samples < 1:
            raise ValueError("horizon and samples must be at least 1")
        if self.replan not in ("predict", "perceive"):
            raise ValueError(f"unknown replan {self.replan!r}; choose predict or perceive")
        if self.place_region not in ("shelf", "side_table", "both"):
            raise ValueError(f"unknown place_region {self.place_region!r}; choose shelf, side_table or both")
        if self.target_by is not None and self.target_by not in TARGET_BY:
            raise ValueError(
                f"unknown target_by {self.target_by!r}; choose {', '.join(TARGET_BY)} (or None: by obs mode)"
            )
        if self.target_by == "clip" and not self.clip_weights:
            raise ValueError("target_by='clip' needs clip_weights, a local CLIP folder in the Hugging Face layout")
        if self.clip_weights and self.target_by != "clip":
            raise ValueError(f"clip_weights is for target_by='clip', not {self.target_by!r}")


@dataclass
class PickPlace:
    grasp: Grasp
    place: np.ndarray | None  # [4,4] gripper pose at release; None: carry the object out to the bin
    move: np.ndarray  # [4,4] world transform of the object (prediction)
    slot: int  # side-table slot, or -1 for a spot inside the shelf


def _rz(yaw: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


class RetrievalAgent(Agent):
    """MPC retrieval from one recognition (`RetrievalConfig.replan`)."""

    name = "retrieval"

    def __init__(self, perception: Perception, config: RetrievalConfig | None = None, seed: int = 0) -> None:
        super().__init__(perception, seed)
        self.config = config or RetrievalConfig()
        self.perceptions = 0  # how many times the scene was perceived this episode
        self.contradiction = ""  # why the last decision perceived again ('' when it did not)
        self.removed_before = 0  # objects out of the shelf before the last step

    # ------------------------------------------------------------------ setup
    def reset(self, obs: dict, info: dict) -> None:
        if "target" not in info:
            raise ValueError("RetrievalAgent needs info['target'] (a TargetRetrieval env)")
        self.target_by = self.config.target_by or default_target_by(obs, info)
        if self.target_by == "id" and ("id" not in info["target"] or ("rgb" in obs and "masks" not in obs)):
            raise ValueError(
                "RetrievalConfig.target_by='id' needs obs_mode='rgb+masks': with obs_mode='rgb' the env gives no "
                "simulator id (and the segmenter's ids are not the simulator's); use target_by='point' or 'text'"
            )
        self.shelf = ShelfGeometry.from_dict(info["shelf"])
        self._motion_for(self.shelf)
        self.info = info
        self.target: int | None = None  # resolved at the first perception (`_resolve_target`)
        self.target_mask: np.ndarray | None = None  # [V,H,W] bool: the pixels the agent takes for the target
        self.rng = np.random.default_rng(self.seed)
        self.decisions = []
        self.perceptions = 0
        self.contradiction = ""
        self.removed_before = 0
        self.used_slots: set[int] = set()
        self.off_shelf: set[int] = set()  # obstacles put down on the side table: they no longer block
        self.pending: PickPlace | None = None  # the last action, whose outcome the prediction assumes
        self.predicted: SceneEstimate | None = None
        table = info["shelf"]["side_table"]
        c, h = np.array(table["center"]), np.array(table["half_extents"])
        self.slots = [
            np.array([c[0] + dx, c[1] + dy, c[2] + h[2]]) for dx in self.config.slots_x for dy in self.config.slots_y
        ]
        t = time.perf_counter()
        self._recognise(obs, info)
        self.setup_time = time.perf_counter() - t

    def _recognise(self, obs: dict, info: dict, stale: frozenset[int] = frozenset()) -> SceneEstimate:
        """Perceive, and (re)build the target's trajectory set and the obstacles' candidate grasps (kept for
        instances seen where the prediction put them, except `stale` ones: the last step failed on them)."""
        scene = perceive_checked(self.perception, obs, info)
        self.perceptions += 1
        if "rgb" in obs and "masks" not in obs:  # the segmenter numbers instances anew each time: track them
            scene = self._track(scene)
        if self.target is None:
            self._resolve_target(obs, info, scene)
        self.explained = inside_fractions(scene, obs)  # how well the reconstruction explains its own masks
        if self.target not in scene.instances:
            raise NoPlan(NoPlanStage.TARGET_LOST, f" (instance {self.target})", lost_of(scene))
        unmoved = self._unmoved(scene) - stale
        others = scene.without(self.target)
        kept = {j: self.obstacle_grasps[j] for j in others.instances if j in unmoved}
        fresh = SceneEstimate({j: v for j, v in others.instances.items() if j not in kept}, scene.source)
        attach = self.config.planner.check_target_vs_obstacles
        self.obstacle_grasps = kept | candidate_grasps(fresh, self.rng, self.config.obstacle_grasp, self.shelf, attach)
        # id(grasp) -> (joint paths of its pick, wrist link poses along them), carry home checked; None if not.
        # The kept grasps' plans hold: they depend on the grasp pose and the shelf only.
        live = {id(g) for gs in kept.values() for g in gs}
        self.plans = {k: v for k, v in getattr(self, "plans", {}).items() if k in live}
        self.predicted = scene
        if self.target in unmoved:  # IK depends on the shelf only: the trajectory set holds
            return scene
        cands = candidate_grasps(
            SceneEstimate({self.target: scene.instances[self.target]}, scene.source),
            self.rng,
            self.config.planner.grasp,
            self.shelf,
            attach,
        )[self.target]
        self.target_set: list[Grasp] = []
        self.target_arm: list[list] = []  # wrist link poses along each target trajectory
        self.target_paths: list[list] = []  # its joint paths (the carry out starts where they end)
        budget = self.motion.ik_checks + 80
        for g in cands:  # best first; IK depends on the shelf only, so the set holds while the target stays
            if len(self.target_set) >= self.config.target_trajectories or self.motion.ik_checks > budget:
                break
            paths = self.motion.grasp_paths(g.pose)
            if paths is not None:
                self.target_set.append(g)
                self.target_arm.append(self.motion.arm_link_poses(paths))
                self.target_paths.append(paths)
        if not self.target_set:
            raise NoPlan(NoPlanStage.NO_TARGET_TRAJECTORY, " even in an empty shelf")
        return scene

    def _resolve_target(self, obs: dict, info: dict, scene: SceneEstimate) -> None:
        """The prompt's instance in perception's ids (`target_by`); NoPlan when it names none perception found."""
        if self.target_by == "id":  # the simulator's id: the masks' ids (reset checked that there are masks)
            self.target = int(info["target"]["id"])
            self.target_mask = np.asarray(obs["masks"]) == self.target if "masks" in obs else None
            return
        views = segmented_views(self.perception, obs, info)
        try:
            self.target = make_resolver(self.target_by, self.config.clip_weights).resolve(info["target"], views, scene)
        except TargetUnresolved as err:
            raise NoPlan(NoPlanStage.TARGET_LOST, f" (the prompt: {err})", lost_of(scene)) from None
        self.target_mask = np.asarray(views.masks) == self.target

    def _track(self, scene: SceneEstimate, within: float = 0.05) -> SceneEstimate:
        """The scene with each instance named after the predicted instance whose hull centre is nearest (within
        `within` m; one to one, nearest pairs first), the rest given ids no prediction uses. From RGB the ids
        are the segmenter's of this perception, so without this a re-perception would rename the target."""
        if self.predicted is None:
            return scene
        old = {i: np.asarray(v.hull.bounds).mean(0) for i, v in self.predicted.instances.items()}
        new = {i: np.asarray(v.hull.bounds).mean(0) for i, v in scene.instances.items()}
        pairs = sorted((float(np.linalg.norm(new[j] - old[i])), j, i) for j in new for i in old)
        names: dict[int, int] = {}
        for d, j, i in pairs:
            if d < within and j not in names and i not in names.values():
                names[j] = i
        fresh = max([*old, *self.predicted.lost_instances, *new, *scene.lost_instances, 0]) + 1
        for j in [*new, *scene.lost_instances]:
            if j not in names:
                names[j], fresh = fresh, fresh + 1
        return scene.renamed(names)

    def _unmoved(self, scene: SceneEstimate, tol: float = 0.004) -> set[int]:
        """Instances of a new perception whose hull bounds match the prediction within `tol` (m): their
        grasps, plans and (for the target) trajectory set carry over instead of being sampled and planned
        again. Empty on the first recognition."""
        if self.predicted is None or not self.decisions:
            return set()
        old = self.predicted.instances
        return {
            i
            for i, inst in scene.instances.items()
            if i in old and np.max(np.abs(np.asarray(inst.hull.bounds) - np.asarray(old[i].hull.bounds))) < tol
        }

    def _scene(self, obs: dict, info: dict) -> tuple[SceneEstimate, bool]:
        """The scene to plan on, and whether it was perceived now (else: predicted)."""
        if not self.decisions:  # reset perceived for the first decision
            return self.predicted, True
        self.contradiction = self._contradiction(obs, info)
        if self.config.replan == "perceive" or self.contradiction:
            # A step that failed on an instance (closed on air, dropped it, hit something) would be chosen
            # again from the same grasps: those are sampled anew even where the instance did not move.
            failed = self.pending is not None and info.get("reason") is not None
            stale = frozenset({self.pending.grasp.instance_id}) if failed else frozenset()
            return self._recognise(obs, info, stale), True
        return self.predicted, False

    def _contradiction(self, obs: dict, info: dict) -> str:
        """Why the last step's outcome contradicts the prediction ('' when it does not): the step failed,
        the gripper held another object, or the observed masks put an instance outside its predicted
        silhouette (it slid or toppled where it was placed)."""
        if self.pending is None:
            return ""
        if info.get("reason") is not None:
            return f"the step failed ({info['reason']})"
        if "grasped" in info and info["grasped"] != self.pending.grasp.instance_id:
            return f"the gripper held {info.get('grasped')}, not {self.pending.grasp.instance_id}"
        if "held" in info and not info["held"]:  # obs_mode="rgb": the env names no instance
            return f"the gripper held nothing, not {self.pending.grasp.instance_id}"
        off = contradicted(self.predicted, obs, explained=self.explained)
        if off:
            return "observed outside the prediction: " + ", ".join(
                f"{i} ({v:.0%} inside)" for i, v in sorted(off.items())
            )
        return ""

    def _predict(self, pp: PickPlace) -> None:
        """Object permanence: the obstacle is where the place put it, its grasps moved with it."""
        j = pp.grasp.instance_id
        self.predicted = self.predicted.moved(j, pp.move)
        self.obstacle_grasps[j] = [
            replace(g, pose=pp.move @ g.pose, meta=dict(g.meta)) for g in self.obstacle_grasps[j]
        ]
        if pp.slot >= 0:
            self.used_slots.add(pp.slot)
            self.off_shelf.add(j)

    # ------------------------------------------------------------------ model
    def graspability(self, scene: SceneEstimate) -> tuple[int, Grasp]:
        """max_P -C(P) over the target set, and the trajectory achieving it. C(P) counts what the
        gripper (carrying the target's hull on the retreat and the carry out) and the wrist links touch
        along P."""
        world = world_of(scene, self.shelf)
        attach = self.config.planner.check_target_vs_obstacles
        best = (10**6, 0)
        for k, g in enumerate(self.target_set):
            hits = check(world, scene, g, attach_hull=attach).hits
            if len(hits) < best[0]:
                hits = hits | world.arm_hits(self.target_arm[k], ignore={Body.object(self.target)})
            if attach and len(hits) < best[0]:
                hits = hits | carry_hits(world, scene, g, self.motion, self.target_paths[k])
            cost = len(hits)
            if cost < best[0]:
                best = (cost, k)
            if cost == 0:
                break
        return -best[0], self.target_set[best[1]]

    def _place_for(
        self, scene: SceneEstimate, grasp: Grasp, slot: int, frame: np.ndarray | None = None, yaw: float = 0.0
    ) -> PickPlace:
        """Move the object onto a side-table slot, turned about its vertical axis so that the hand's approach
        points along world yaw `yaw` (rad) there; the hand's tilt and the object's uprightness are kept."""
        mesh = scene.instances[grasp.instance_id].mesh
        lo, hi = mesh.bounds
        base = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]])
        spot = self.slots[slot]
        z = (grasp.pose if frame is None else frame)[:3, 2]
        dyaw = yaw - np.arctan2(z[1], z[0])
        to_origin, to_spot = np.eye(4), np.eye(4)
        to_origin[:3, 3] = -base
        to_spot[:3, 3] = spot + np.array([0.0, 0.0, PLACE_DROP])
        move = to_spot @ _rz(dyaw) @ to_origin
        return PickPlace(grasp, move @ (grasp.pose if frame is None else frame), move, slot)

    def _footprint(self, scene: SceneEstimate, i: int) -> tuple[np.ndarray, float]:
        """xy centre and radius of an instance's hull footprint."""
        v = scene.instances[i].hull.vertices
        lo, hi = v.min(0), v.max(0)
        c = 0.5 * (lo[:2] + hi[:2])
        return c, float(np.max(np.linalg.norm(v[:, :2] - c, axis=1)))

    def shelf_spots(self, scene: SceneEstimate, moving: int) -> list[np.ndarray]:
        """Free xy spots in the shelf for `moving`'s footprint, outside the target's approach corridor.

        A spot is free when the footprint keeps `shelf_spot_clearance` to every other footprint and
        the back wall and `shelf_wall_margin` to the side walls; the corridor is the strip from the
        open front to the target, a hand wide (0.21 m). Nearest the obstacle first: a short move
        keeps the arm where the grasp was reachable.
        """
        cfg = self.config
        lo, hi = self.shelf.interior_bounds
        c_m, r_m = self._footprint(scene, moving)
        others = [self._footprint(scene, j) for j in scene.instances if j != moving]
        c_t, r_t = self._footprint(scene, self.target)
        half_corridor = 0.105 + r_t
        m = r_m + cfg.shelf_spot_clearance
        side = r_m + max(cfg.shelf_wall_margin, cfg.shelf_spot_clearance)
        xs = np.arange(lo[0] + m, hi[0] - m + 1e-9, cfg.shelf_spot_spacing)
        ys = np.arange(lo[1] + side, hi[1] - side + 1e-9, cfg.shelf_spot_spacing)
        spots = []
        for x in xs:
            for y in ys:
                p = np.array([x, y])
                if np.linalg.norm(p - c_m) < 0.02:
                    continue  # not a move
                if any(np.linalg.norm(p - c) < r + m for c, r in others):
                    continue
                lateral = abs(y - c_t[1]) - (half_corridor + r_m)
                if lateral < 0 and x < c_t[0] + r_t + r_m:
                    continue
                spots.append((float(np.linalg.norm(p - c_m)), p))
        spots.sort(key=lambda e: e[0])
        return [p for _, p in spots]

    def _place_in_shelf(
        self, scene: SceneEstimate, grasp: Grasp, spot: np.ndarray, frame: np.ndarray | None = None
    ) -> PickPlace:
        """Slide the object to `spot` on the board, the hand keeping its orientation (it went in that way)."""
        c, _ = self._footprint(scene, grasp.instance_id)
        move = np.eye(4)
        move[:2, 3] = spot - c
        move[2, 3] = PLACE_DROP
        return PickPlace(grasp, move @ (grasp.pose if frame is None else frame), move, -1)

    def _obstacle_actions(self, scene: SceneEstimate, budget: list[int]) -> dict[int, list[PickPlace]]:
        """Per obstacle still in the shelf, a few pick-and-place actions checked end to end (`place_check`)."""
        world = world_of(scene, self.shelf)
        cands = {j: g for j, g in self.obstacle_grasps.items() if j in scene.instances and j not in self.off_shelf}
        region = self.config.place_region
        free_slots = [s for s in range(len(self.slots)) if s not in self.used_slots] if region != "shelf" else []
        out: dict[int, list[PickPlace]] = {}
        per_obstacle = max(budget[0] // max(len(cands), 1), 3)
        for j, grasps in cands.items():
            acts, spent = [], 0
            spots = self.shelf_spots(scene, j) if region != "side_table" else []
            for g in grasps:  # those with C(P) = 0, checked as they come: most decisions stop after a few
                if spent >= per_obstacle or len(acts) >= 4 or not (free_slots or spots):
                    break
                if check(world, scene, g).cost != 0:
                    continue
                if id(g) not in self.plans:
                    spent += 1
                    paths = self.motion.grasp_paths(g.pose)
                    ok = paths is not None and carry_clear(world, scene, g, self.motion, paths)
                    self.plans[id(g)] = (paths, self.motion.arm_link_poses(paths)) if ok else None
                plan = self.plans[id(g)]
                if plan is None or not arm_clear(world, g, plan[1]):
                    continue
                paths = plan[0]
                # Place with the hand as the env will really hold the object (the pick may use the flip of
                # g.pose about its approach axis): the same hand pose moved keeps the object upright.
                frame = self.motion.frame(paths[0][-1])
                # One place inside the shelf and one on the side table, where each can be had: the MPC weighs a
                # short move against taking the obstacle out of the shelf. With the first feasible place alone
                # (nearest shelf spots first) it shuffled two obstacles a few centimetres back and forth until
                # the step limit (retrieval-4 seed 1002: nine in-shelf moves, the side table never used).
                in_shelf = [self._place_in_shelf(scene, g, p, frame) for p in spots[: self.config.shelf_spots_tried]]
                on_table = [
                    self._place_for(scene, g, s, frame, np.deg2rad(yaw))
                    for s in free_slots[:2]
                    for yaw in self.config.table_yaws_deg
                ]
                for tries in (in_shelf, on_table):
                    for pp in tries:
                        place_paths = self.motion.place_paths(pp.place)
                        if place_paths is None:
                            continue
                        checked = place_check(world, scene, g, self.motion, paths, place_paths)
                        if checked.ok:  # the prediction is where FK says the object ends up
                            acts.append(replace(pp, move=checked.move))
                            break
            if acts:
                out[j] = acts
        return out

    def _free_target_trajectories(self, scene: SceneEstimate) -> int:
        """How many target trajectories have C(P) = 0 (gripper with the target's hull, and the wrist)."""
        world = world_of(scene, self.shelf)
        attach = self.config.planner.check_target_vs_obstacles
        ignore = {Body.object(self.target)}
        return sum(
            1
            for k, g in enumerate(self.target_set)
            if check(world, scene, g, attach_hull=attach).cost == 0
            and not world.arm_hits(self.target_arm[k], ignore)
            and not (attach and carry_hits(world, scene, g, self.motion, self.target_paths[k]))
        )

    # ------------------------------------------------------------------ decide
    def act(self, obs: dict, info: dict | None = None) -> dict:
        last = info or {}
        out_now = int(last.get("removed_count", len(last.get("removed", []))))  # objects out of the shelf
        if self.pending is not None and self.pending.place is None and last.get("reason", "") is None:
            # A clean carry out took something out of the shelf and the episode goes on: what the agent took for
            # the target (from a prompt, or a user's --target) was another object.
            if out_now > self.removed_before:
                raise NoPlan(NoPlanStage.TARGET_GONE, " after its carry out: the episode went on (another object)")
        self.removed_before = out_now
        t = time.perf_counter()
        ik0 = self.motion.ik_checks
        scene, perceived = self._scene(obs, info or self.info)
        score, best_target = self.graspability(scene)
        if score == 0:  # carry the target out to the bin
            pp = PickPlace(best_target, None, np.eye(4), -1)
            free = self._free_target_trajectories(scene)
            self.pending = pp
            return self._record(t, ik0, pp, "target graspable: retrieving it", score, free, 0, perceived)
        budget = [self.config.planner.max_ik_checks]
        actions = self._obstacle_actions(scene, budget)
        if not actions:
            raise NoPlan(NoPlanStage.NO_OBSTACLE_MOVE, ", and the target is blocked")
        value, seq = self._best_sequence(scene, [a for acts in actions.values() for a in acts])
        self.predicted = scene
        self._predict(seq[0])
        self.pending = seq[0]
        note = f"obstacle move, predicted graspability {value:+.2f}"
        # No target trajectory is collision-free (that is why an obstacle moves): after_collision 0.
        return self._record(t, ik0, seq[0], note, score, 0, self.config.samples, perceived)

    def _best_sequence(self, scene: SceneEstimate, flat: list[PickPlace]) -> tuple[float, list[PickPlace]]:
        """The MPC: `samples` random sequences of up to `horizon` obstacle moves, each valued by the predicted
        scene's graspability less a small cost per move; the best (value, sequence).

        The samples repeat prefixes (8 samples of a few actions), so each distinct prefix's predicted scene and
        graspability are computed once: the same numbers, the same random draws, one world per prefix."""
        memo: dict[tuple[int, ...], tuple[SceneEstimate, int]] = {(): (scene, 0)}

        def after(seq: list[PickPlace]) -> tuple[SceneEstimate, int]:
            key = tuple(id(a) for a in seq)
            if key not in memo:
                before, _ = after(seq[:-1])
                predicted = before.moved(seq[-1].grasp.instance_id, seq[-1].move)
                memo[key] = (predicted, self.graspability(predicted)[0])
            return memo[key]

        best = None
        for _ in range(self.config.samples):
            seq = [flat[int(self.rng.integers(len(flat)))]]
            moved = {seq[0].grasp.instance_id}
            for _ in range(self.config.horizon - 1):
                if after(seq)[1] == 0:
                    break
                rest = [a for a in flat if a.grasp.instance_id not in moved]
                if not rest:
                    break
                seq.append(rest[int(self.rng.integers(len(rest)))])
                moved.add(seq[-1].grasp.instance_id)
            value = after(seq)[1] - 0.01 * len(seq)
            if best is None or value > best[0]:
                best = (value, seq)
        return best

    def _record(
        self,
        t: float,
        ik0: int,
        pp: PickPlace,
        note: str,
        score: int,
        after_collision: int,
        sequences: int,
        perceived: bool,
    ) -> dict:
        """Log the decision and build its action (`CARRY_OUT` when `pp.place` is None). The counts are
        of the target set: its IK-feasible trajectories (candidates_sampled, after_ik) and those with
        C(P) = 0 in the current scene (after_collision)."""
        grasp = pp.grasp.action()
        place = None if pp.place is None else pose_to_vector(pp.place)
        self.decisions.append(
            Decision(
                step=len(self.decisions),
                planning_time=time.perf_counter() - t + (self.setup_time if not self.decisions else 0.0),
                candidates_sampled=len(self.target_set),
                after_collision=after_collision,
                after_ik=len(self.target_set),
                ik_checks=self.motion.ik_checks - ik0,
                instance_id=pp.grasp.instance_id,
                grasp=grasp.round(5).tolist(),
                place=None if place is None else place.round(5).tolist(),
                note=note,
                extra={
                    "graspability": score,
                    "perceived": perceived,
                    "perceptions": self.perceptions,
                    "contradiction": self.contradiction,
                },
                sequences_sampled=sequences,
            )
        )
        mode = ActionMode.CARRY_OUT if place is None else ActionMode.PLACE
        return {
            "mode": int(mode),
            "grasp": grasp.astype(np.float32),
            "place": (pose_to_vector(np.eye(4)) if place is None else place).astype(np.float32),  # ignored on CARRY_OUT
        }
