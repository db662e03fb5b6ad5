"""The shelf environments: a Panda in front of a shelf compartment, two front RGB cameras, pick-and-place actions.

`ShelfEnv` holds what both tasks share (scene, cameras, observation, action checks, execution);
`ShelfDeclutterEnv` and `TargetRetrievalEnv` differ in their action space, in how a scene is
sampled and in when it ends. The class docstrings are the spec of each env.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from dreamgrasp_env.envs.blocking import is_retrieval_scene
from dreamgrasp_env.envs.executor import BIN_Q, PickPlaceExecutor, StepOutcome
from dreamgrasp_env.envs.ground_truth import GroundTruth, instance_truth
from dreamgrasp_env.envs.hard import HardStyle, PoseDraw, draw_textures, lay_down, turn_handles
from dreamgrasp_env.envs.scene import (
    FINGER_ROOM,
    GAP,
    SIDE_MARGIN,
    PlacedObject,
    SceneRejected,
    build_scene,
    choose_instances,
    sample_placements,
)
from dreamgrasp_env.objects.library import OBJECT_SPLITS, ObjectLibrary, default_library
from dreamgrasp_env.protocol import ActionMode, StepReason
from dreamgrasp_env.sim.bin import Bin
from dreamgrasp_env.sim.bullet import BodyKind, BulletSim
from dreamgrasp_env.sim.camera import DEFAULT_LIGHTING, CameraConfig, Lighting, random_lighting, render
from dreamgrasp_env.sim.kinematics import PandaKinematics
from dreamgrasp_env.sim.panda import Panda
from dreamgrasp_env.sim.shelf import Shelf, ShelfBox, ShelfConfig
from dreamgrasp_env.utils.transforms import vector_to_pose

MAX_OBJECTS = 8
MAX_DRAWS = 50
OBS_MODES = ("rgb+masks", "rgb")
QUAT_NORM_TOL = 0.05
WORKSPACE_LIMIT = 1.0  # |coordinate| bound of the action Box, metres (the Panda reaches < 0.9 m)


def default_cameras(image_size: int = 256, baseline: float = 0.36) -> list[CameraConfig]:
    """Two front cameras looking into the compartment through its open front, `baseline` apart."""
    target = (0.70, 0.0, 0.30)
    return [
        CameraConfig(name, image_size, image_size, 68.0, eye=(0.14, y, 0.48), target=target)
        for name, y in (("front_left", baseline / 2), ("front_right", -baseline / 2))
    ]


def third_person_camera(width: int = 320, height: int = 240) -> CameraConfig:
    return CameraConfig("third_person", width, height, 50.0, eye=(-0.35, -1.25, 0.95), target=(0.4, 0.0, 0.3))


def _is_int(x) -> bool:
    """An int argument: Python or NumPy integers, not bools (True is an int to isinstance)."""
    return isinstance(x, int | np.integer) and not isinstance(x, bool)


def pose_space() -> spaces.Box:
    """A pose 7-vector [x, y, z, qx, qy, qz, qw] of the grasp-target frame (z = approach), world frame."""
    low = np.array([-WORKSPACE_LIMIT] * 3 + [-1.0] * 4, dtype=np.float32)
    return spaces.Box(low, -low, (7,), np.float32)


class ShelfEnv(gym.Env):
    """Shared machinery of the shelf tasks; subclasses define the action space, sampling, reward and termination.

    A step runs one pick-and-place primitive: joint move to a stage pose outside the shelf,
    straight approach along the gripper's z axis, close with 40 N, lift, straight retreat, carry,
    release, home. All segments are planned before anything moves; an infeasible pose is a failed
    step (`info["reason"] == "unreachable"`) and the robot stays put.

    The scene: the compartment in front of the robot (`ShelfConfig`), the side table where retrieval may put
    obstacles down, and the bin on its small table under the hand at home (`dreamgrasp_env.sim.bin`): an
    object carried out is released there, falls into the bin, is counted out and then taken out of the
    simulation. The third-person camera shows the bin; neither observation camera sees it.

    `info` after a step: `is_success`, `collision` (bool), `collision_bodies` (pairs of names),
    `contacts` (the same as data: a list of {"a", "b", "phase", "early"}, each side {"kind", "id", "label", "link"}),
    `phase` (the primitive's phase when it stopped, "" when nothing moved), `grasped` (instance id or None),
    `removed` (instance ids out of the compartment), `reason` (a `StepReason` value or None on a clean
    step), `detail` (words made from those fields), `sim_time` (s), `steps`.

    `reset(options=...)`: `{"objects": [instance names]}` stands exactly these instances in the shelf; with
    `"pose": "upright" | "lying K" | "handle to camera K"` (hard declutter scenes) each stands in that pose.

    A malformed action (not a dict, a missing or unknown key, a wrong shape, NaN or inf, a bad
    mode) raises `ValueError`; a quaternion far from unit norm is a failed step with reason
    `"invalid_action"`, a position out of reach one with `"unreachable"`.

    `render_substeps=N` (with `render_mode="rgb_array"`; 0, the default, is off) renders the third-person
    camera every N physics steps of a step's motion into `substep_frames` (that step's frames; `render_fps`
    becomes the physics rate over N), which `dreamgrasp_env.wrappers.RecordVideo` writes into the video.

    Arguments (keyword only):

    | argument | default | meaning |
    |---|---|---|
    | `num_objects` | the task's (declutter 2-5, retrieval 4) | an int, or (min, max) drawn per reset |
    | `image_size` | 256 | both cameras' width and height, pixels |
    | `obs_mode` | "rgb+masks" | "rgb": the two images alone, no simulator masks or ids |
    | `render_mode` | None | "rgb_array": `render()` gives the third-person camera |
    | `max_steps` | 2 per object + 2 | steps before truncation |
    | `object_split` | "test" (v0 ids: "train") | "train", "test" (= easy), "hard", "all"; the CLI's default too |
    | `render_substeps` | 0 | see above |
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 4}
    task_name = "base"
    default_num_objects: int | tuple[int, int] = (2, 5)
    min_objects = 1
    max_draws = MAX_DRAWS  # scene draws per reset before giving up
    object_gap = GAP  # smallest footprint gap between objects in the default sampler

    def __init__(
        self,
        *,
        num_objects: int | tuple[int, int] | None = None,
        image_size: int = 256,
        obs_mode: str = "rgb+masks",
        render_mode: str | None = None,
        max_steps: int | None = None,
        object_split: str = "test",
        shelf: ShelfConfig | None = None,
        cameras: list[CameraConfig] | None = None,
        library: ObjectLibrary | None = None,
        render_substeps: int = 0,
        **unknown: Any,
    ) -> None:
        # Every argument is checked before anything is built; each error is one line naming the argument.
        if unknown:
            raise ValueError(f"{type(self).__name__}: unknown argument(s) {sorted(unknown)}")
        self.num_objects_range = self._check_num_objects(
            num_objects if num_objects is not None else self.default_num_objects
        )
        self._check_arguments(
            image_size, obs_mode, render_mode, max_steps, object_split, shelf, cameras, library, render_substeps
        )
        self.library = library if library is not None else default_library()
        self.object_pool = self.library.names(object_split)
        self.object_split = object_split
        self.hard = object_split == "hard"  # textures, objects on their side, lighting by seed (envs.hard)
        self.lighting: Lighting = DEFAULT_LIGHTING
        self.hard_style: HardStyle | None = None
        self.image_size = int(image_size)
        self.obs_mode = obs_mode
        self.render_mode = render_mode
        self.max_steps_arg = max_steps
        self.shelf = Shelf(shelf)
        self.cameras = [
            c if (c.width, c.height) == (self.image_size,) * 2 else c.with_size(self.image_size, self.image_size)
            for c in (list(cameras) if cameras is not None else default_cameras(self.image_size))
        ]
        b = self.shelf.interior_bounds
        self.side_table = ShelfBox("side_table", (0.36, -0.72, (b[0, 2]) / 2), (0.16, 0.14, b[0, 2] / 2))
        self.bin = Bin()  # under the hand at home (dreamgrasp_env.sim.bin)

        self.sim = BulletSim(gui=render_mode == "human")
        self._start_substep_frames(int(render_substeps))
        self.kin = PandaKinematics()
        # The executor's IK and free moves keep clear of the furniture: the shelf, the side table and the bin's
        # walls (a move from home to a low pre-grasp can swing the forearm down to the bin's rim near the base,
        # declutter-4-hard-dev seed 7; then the free move detours around it, `sim.free_motion`).
        self.kin.add_box_obstacles([*self.shelf.boxes, self.side_table, *self.bin.boxes])
        self._bin_q = BIN_Q
        self.objects: dict[int, PlacedObject] = {}
        self.removed: list[int] = []
        self.steps = 0
        self._ended = True
        self.observation_space = self._observation_space()
        self.action_space = self._action_space()

    def _check_arguments(
        self, image_size, obs_mode, render_mode, max_steps, object_split, shelf, cameras, library, render_substeps
    ) -> None:
        """ValueError, one line naming the argument, for the first constructor argument of a wrong type or value."""
        if not _is_int(image_size) or not 16 <= image_size <= 2048:
            raise ValueError(f"image_size must be an int in [16, 2048], got {image_size!r}")
        if not isinstance(obs_mode, str) or obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {OBS_MODES}, got {obs_mode!r}")
        if render_mode is not None and (
            not isinstance(render_mode, str) or render_mode not in self.metadata["render_modes"]
        ):
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        if max_steps is not None and (not _is_int(max_steps) or max_steps < 1):
            raise ValueError(f"max_steps must be a positive int, got {max_steps!r}")
        if not isinstance(object_split, str) or object_split not in OBJECT_SPLITS:
            raise ValueError(f"object_split must be one of {', '.join(OBJECT_SPLITS)}, got {object_split!r}")
        if shelf is not None and not isinstance(shelf, ShelfConfig):
            raise ValueError(f"shelf must be a ShelfConfig or None, got {type(shelf).__name__} {shelf!r}")
        if cameras is not None:
            want = "cameras must be a list of two CameraConfig"
            if not isinstance(cameras, list | tuple):
                raise ValueError(f"{want}, got {type(cameras).__name__} {cameras!r}")
            bad = [c for c in cameras if not isinstance(c, CameraConfig)]
            if bad:
                raise ValueError(f"{want}, got an element of type {type(bad[0]).__name__}: {bad[0]!r}")
            if len(cameras) != 2:
                raise ValueError(f"cameras: the observation has two views, got {len(cameras)} cameras")
        if not _is_int(render_substeps) or render_substeps < 0:
            raise ValueError(f"render_substeps must be an int >= 0 (0: off), got {render_substeps!r}")
        if render_substeps and render_mode != "rgb_array":
            raise ValueError(f"render_substeps needs render_mode='rgb_array', got {render_mode!r}")
        if library is not None and not isinstance(library, ObjectLibrary):
            raise ValueError(f"library must be an ObjectLibrary or None, got {type(library).__name__} {library!r}")

    def _start_substep_frames(self, every: int) -> None:
        """Opt-in video frames inside a step: every `every` physics steps of the motion, one third-person frame
        into `substep_frames` (the last step's; dreamgrasp_env.wrappers.RecordVideo puts them in the video), and
        `render_fps` becomes the physics rate over `every`. 0: off."""
        self.render_substeps = every
        self.substep_frames: list[np.ndarray] = []
        if self.render_substeps:
            dt = self.sim.client.getPhysicsEngineParameters()["fixedTimeStep"]
            self.metadata = {**self.metadata, "render_fps": max(1, round(1.0 / (dt * self.render_substeps)))}

    def _observation_space(self) -> spaces.Dict:
        """Two views' RGB (and masks with obs_mode "rgb+masks"), their cameras, and the arm's joint positions."""
        H = W = self.image_size
        obs = {
            "rgb": spaces.Box(0, 255, (2, H, W, 3), np.uint8),
            "intrinsic_cv": spaces.Box(0.0, 1e5, (2, 3, 3), np.float32),
            "extrinsic_cv": spaces.Box(-10.0, 10.0, (2, 4, 4), np.float32),
            "cam2world": spaces.Box(-10.0, 10.0, (2, 4, 4), np.float32),
            "joint_positions": spaces.Box(
                self.kin.lower.astype(np.float32), self.kin.upper.astype(np.float32), (9,), np.float32
            ),
        }
        if self.obs_mode == "rgb+masks":
            obs["masks"] = spaces.Box(0, MAX_OBJECTS, (2, H, W), np.uint8)
        return spaces.Dict(obs)

    def _action_space(self) -> spaces.Dict:
        raise NotImplementedError

    # ------------------------------------------------------------------ configuration
    def _check_num_objects(self, n) -> tuple[int, int]:
        if _is_int(n):
            lo = hi = n
        elif isinstance(n, tuple | list) and len(n) == 2 and all(_is_int(x) for x in n):
            lo, hi = n
        else:
            raise ValueError(f"num_objects must be an int or a (min, max) pair of ints, got {type(n).__name__} {n!r}")
        if lo > hi:
            raise ValueError(f"num_objects (min, max) needs min <= max, got {n!r}")
        if not (self.min_objects <= lo <= hi <= MAX_OBJECTS):
            raise ValueError(
                f"num_objects must be an int or (min, max) within [{self.min_objects}, {MAX_OBJECTS}], got {n!r}"
            )
        return int(lo), int(hi)

    @property
    def max_steps(self) -> int:
        return self.max_steps_arg or 2 * len(self.objects or [0]) + 2

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        self._requested, self._pose = self._check_options(options)
        for draw in range(self.max_draws):  # noqa: B007 - `draw` is reported after the loop
            self._build_world()
            n = int(rng.integers(self.num_objects_range[0], self.num_objects_range[1] + 1))
            n = len(self._requested) if self._requested else n
            try:
                objects = self._sample_scene(rng, n)
            except SceneRejected:
                continue
            if objects is not None:
                break
        else:
            raise RuntimeError(f"no valid scene in {self.max_draws} draws; fewer objects or a larger shelf would fit")
        self.bin.build(self.sim)  # after the scene has settled: the objects' bodies and settling are as without it
        self.lighting = random_lighting(rng) if self.hard else DEFAULT_LIGHTING
        self.objects = {o.instance_id: o for o in objects}
        for o in objects:
            self.sim.register(f"object {o.instance_id} ({o.label})", o.body, BodyKind.OBJECT, o.instance_id, o.label)
        self.removed = []
        self.steps = 0
        self.substep_frames = []
        self._ended = False
        self._scene_draws = draw + 1
        return self._observation(), self._reset_info()

    def _check_options(self, options: dict | None) -> tuple[list[str] | None, PoseDraw | None]:
        """`options={"objects": [names]}` stands exactly these library instances in the shelf (any split);
        `"pose": "upright" | "lying K" | "handle to camera K"` (hard split, with "objects") stands each of them in
        that pose instead of a drawn one, as the acceptance check (`agents.evaluation.library_check`) needs."""
        if not options:
            return None, None
        unknown = sorted(set(options) - {"objects", "pose"})
        if unknown:
            raise ValueError(f"reset options: unknown key(s) {unknown}; the options are 'objects' and 'pose'")
        if "objects" not in options:
            raise ValueError("reset options: 'pose' needs 'objects', the instances to stand in it")
        names = self._check_objects(options["objects"])
        if "pose" not in options:
            return names, None
        if not self.hard:
            raise ValueError("reset options['pose']: only the hard split (object_split='hard') draws poses")
        pose = options["pose"] if isinstance(options["pose"], PoseDraw) else PoseDraw.parse(options["pose"])
        for name in names:
            pose.check(self.library, name, len(self.cameras))
        return names, pose

    def _check_objects(self, names) -> list[str]:
        if isinstance(names, str) or not isinstance(names, list | tuple) or not names:
            raise ValueError(f"reset options['objects'] must be a non-empty list of instance names, got {names!r}")
        missing = [n for n in names if n not in self.library.specs]
        if missing or len(set(names)) != len(names):
            raise ValueError(f"reset options['objects']: unknown or repeated instance names {missing or names}")
        if not 1 <= len(names) <= MAX_OBJECTS:
            raise ValueError(f"reset options['objects']: 1 to {MAX_OBJECTS} names, got {len(names)}")
        return list(names)

    def _build_world(self) -> None:
        """A fresh world every reset, so the same seed gives bit-identical physics whatever came before."""
        self.sim.reset()
        c = self.sim.client
        self.plane = self.sim.register("plane", c.loadURDF("plane.urdf"), BodyKind.GROUND)
        self.shelf.build(self.sim)
        t = self.side_table
        col = c.createCollisionShape(c.GEOM_BOX, halfExtents=t.half_extents)
        vis = c.createVisualShape(c.GEOM_BOX, halfExtents=t.half_extents, rgbaColor=(0.55, 0.55, 0.6, 1))
        self.sim.register("side_table", c.createMultiBody(0.0, col, vis, basePosition=t.center), BodyKind.FIXTURE)
        self.robot = Panda(self.sim)
        self.executor = PickPlaceExecutor(self.sim, self.robot, self.kin, self.shelf)
        if self.render_substeps:
            self.executor.client = _FrameHook(self.executor.client, self.render_substeps, self._substep_frame)

    def _substep_frame(self) -> None:
        self.substep_frames.append(render(self.sim.client, third_person_camera(), lighting=self.lighting).rgb)

    def _sample_scene(self, rng: np.random.Generator, n: int) -> list[PlacedObject] | None:
        if self._requested:
            assets = [self.library.asset(name) for name in self._requested]
        else:
            assets = choose_instances(rng, self.library, self.object_pool, n)
        style = self.hard_style = HardStyle() if self.hard else None
        if style is not None:
            assets = lay_down(rng, self.library, assets, style, self._pose)
        placements = sample_placements(rng, assets, self.shelf, gap=self.object_gap)
        if placements is None:
            return None
        if style is not None:
            turn_handles(rng, assets, placements, self.cameras, style, self._pose)
        return build_scene(self.sim.client, self.shelf, assets, placements, rng, self._textures(rng, len(assets)))

    def _textures(self, rng: np.random.Generator, n: int) -> list | None:
        """Hard scenes print every object (envs.hard); the others are plain colours."""
        if not self.hard:
            return None
        self.hard_style = self.hard_style or HardStyle(poses=["upright"] * n)
        return draw_textures(rng, n, self.hard_style)

    def _reset_info(self) -> dict:
        return {
            "labels": {i: o.label for i, o in self.objects.items()},
            "instances": {i: o.asset.spec.name for i, o in self.objects.items()},
            "shelf": {
                **self.shelf.as_dict(),
                "side_table": {
                    "center": list(self.side_table.center),
                    "half_extents": list(self.side_table.half_extents),
                },
            },
            "scene_draws": self._scene_draws,
            "max_steps": self.max_steps,
            **({"hard": {**self.hard_style.as_dict(), "lighting": self.lighting.as_dict()}} if self.hard else {}),
        }

    # ------------------------------------------------------------------ observation
    def _observation(self) -> dict[str, np.ndarray]:
        c = self.sim.client
        rgbs, masks = [], []
        body_to_id = {o.body: i for i, o in self.objects.items() if i not in self.removed}
        for cam in self.cameras:
            img = render(c, cam, lighting=self.lighting)
            rgbs.append(img.rgb)
            if self.obs_mode == "rgb+masks":
                m = np.zeros(img.body_ids.shape, dtype=np.uint8)
                for body, i in body_to_id.items():
                    m[img.body_ids == body] = i
                masks.append(m)
        obs = {
            "rgb": np.stack(rgbs),
            "intrinsic_cv": np.stack([c.intrinsic_cv for c in self.cameras]).astype(np.float32),
            "extrinsic_cv": np.stack([c.extrinsic_cv for c in self.cameras]).astype(np.float32),
            "cam2world": np.stack([c.cam2world for c in self.cameras]).astype(np.float32),
            "joint_positions": np.clip(self.robot.joint_positions(), self.kin.lower, self.kin.upper).astype(np.float32),
        }
        if masks:
            obs["masks"] = np.stack(masks)
        return obs

    # ------------------------------------------------------------------ ground truth
    def ground_truth(self) -> GroundTruth:
        """Objects still in the scene as the simulator knows them (for oracles and metrics only)."""
        c = self.sim.client
        return GroundTruth(
            {
                i: instance_truth(c, o.body, i, o.label, o.asset.spec.name, o.asset.mesh, o.asset.collision_pieces)
                for i, o in self.objects.items()
                if i not in self.removed
            }
        )

    # ------------------------------------------------------------------ step
    def _parse_action(self, action: Any) -> tuple[np.ndarray, np.ndarray | None]:
        """(grasp pose vector, place pose vector or None for a carry out); ValueError on a malformed action."""
        raise NotImplementedError

    def _check_keys(self, action: Any) -> None:
        expected = list(self.action_space.spaces)
        if not isinstance(action, Mapping):
            raise ValueError(f"action must be a dict with keys {expected}, got {type(action).__name__}")
        missing = [k for k in expected if k not in action]
        if missing:
            raise ValueError(f"action is missing key(s) {missing}; {self._id} expects keys {expected}")
        unknown = sorted(str(k) for k in action if k not in expected)
        if unknown:
            raise ValueError(f"action has unknown key(s) {unknown}; {self._id} expects keys {expected}")

    @property
    def _id(self) -> str:
        return self.spec.id if self.spec is not None else type(self).__name__

    @staticmethod
    def _parse_pose(action: Mapping, key: str) -> np.ndarray:
        value = np.asarray(action[key], dtype=np.float64)
        if value.shape != (7,):
            raise ValueError(
                f"action[{key!r}] must have shape (7,) = position[3] + quaternion xyzw[4], got {value.shape}"
            )
        if not np.all(np.isfinite(value)):
            raise ValueError(f"action[{key!r}] contains NaN or inf: {value.tolist()}")
        return value

    def step(self, action: dict):
        if self._ended:
            raise RuntimeError("step() called on an ended episode; call reset() first")
        grasp, place = self._parse_action(action)
        self.substep_frames = []
        self.steps += 1
        outcome = (
            self._validate_pose(grasp, "grasp") or (place is not None and self._validate_pose(place, "place")) or None
        )
        if outcome is None:
            outcome = self._execute(grasp, place)
        reward, terminated, success = self._evaluate(outcome)
        truncated = not terminated and self.steps >= self.max_steps
        self._ended = terminated or truncated
        info = self._step_info(outcome, success)
        return self._observation(), reward, terminated, truncated, info

    def _validate_pose(self, pose: np.ndarray, key: str) -> StepOutcome | None:
        norm = float(np.linalg.norm(pose[3:]))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            return StepOutcome(
                reason=StepReason.INVALID_ACTION, detail=f"{key} quaternion norm {norm:.3f} is far from 1"
            )
        if np.any(np.abs(pose[:3]) > WORKSPACE_LIMIT):
            return StepOutcome(
                reason=StepReason.UNREACHABLE,
                detail=f"{key} position {pose[:3].round(3).tolist()} is out of the Panda's reach (|x|,|y|,|z| <= 1 m)",
            )
        if np.linalg.norm(pose[:3]) > 1.0 or pose[2] < 0.0:
            return StepOutcome(
                reason=StepReason.UNREACHABLE,
                detail=f"{key} position {pose[:3].round(3).tolist()} is out of the Panda's reach",
            )
        return None

    def _execute(self, grasp: np.ndarray, place: np.ndarray | None) -> StepOutcome:
        bodies = {o.body for i, o in self.objects.items() if i not in self.removed}
        place_pose = None if place is None else vector_to_pose(place)
        outcome = self.executor.execute(vector_to_pose(grasp), bodies, place_pose, self._bin_q)
        c = self.sim.client
        # Let released objects land, then count what is out of the compartment.
        for _ in range(60):
            c.stepSimulation()
        for i, o in self.objects.items():
            if i in self.removed:
                continue
            pos = np.array(c.getBasePositionAndOrientation(o.body)[0])
            if not self.shelf.contains(pos, margin=-0.01):
                self.removed.append(i)
                if o.body == outcome.grasped and outcome.released_in_bin:
                    c.removeBody(o.body)  # in the bin: gone from the scene
        return outcome

    def _instance_of(self, body: int | None) -> int | None:
        return next((i for i, o in self.objects.items() if o.body == body), None)

    def _step_info(self, outcome: StepOutcome, success: bool) -> dict:
        return {
            "is_success": success,
            "collision": outcome.collision,
            "collision_bodies": outcome.collision_bodies,
            "contacts": [c.as_dict() for c in outcome.contacts],
            "phase": outcome.phase,
            "grasped": self._instance_of(outcome.grasped),
            "removed": list(self.removed),
            "reason": None if outcome.reason is None else outcome.reason.value,
            "detail": outcome.detail,
            "sim_time": outcome.sim_time,
            "steps": self.steps,
        }

    def _evaluate(self, outcome: StepOutcome) -> tuple[float, bool, bool]:
        raise NotImplementedError

    # ------------------------------------------------------------------ render / close
    def render(self):
        if self.render_mode == "rgb_array":
            return render(self.sim.client, third_person_camera(), lighting=self.lighting).rgb
        return None

    def close(self) -> None:
        if getattr(self, "sim", None) is not None:
            self.sim.close()
            self.kin.close()
            self.sim = None


class _FrameHook:
    """The executor's physics client, calling `on_frame` after every `every`-th stepSimulation (the rest forwarded)."""

    def __init__(self, client: Any, every: int, on_frame) -> None:
        self._client, self._every, self._on_frame, self._count = client, every, on_frame, 0

    def stepSimulation(self, *args: Any, **kwargs: Any) -> Any:
        out = self._client.stepSimulation(*args, **kwargs)
        self._count += 1
        if self._count % self._every == 0:
            self._on_frame()
        return out

    def __getattr__(self, name: str) -> Any:
        return getattr(self._client, name)


class ShelfDeclutterEnv(ShelfEnv):
    """Remove every object from the shelf without a collision (the paper's sequential declutter).

    Action: `Dict(grasp=Box(7))`. `grasp` is the pose [x, y, z, qx, qy, qz, qw] (world frame,
    quaternion xyzw, normalised by the env) of `panda_grasptarget`, the point between the
    fingertips, whose z axis is the approach direction. The grasped object is always carried out
    of the shelf to the bin beside the robot. A grasp turned 180 degrees about its approach axis is
    the same grasp; the planner may use either.

    Reward: the number of objects newly out of the compartment. Terminates on a collision or when
    every object is out; `info["is_success"]` then says whether it was cleared without a collision.
    Truncates after `max_steps` (default 2 per object + 2).

    Objects stand at least `FINGER_ROOM` (2 cm) apart, footprint to footprint: the task is picking,
    not pushing, and closer neighbours leave no room for a finger on either side (protocol v2; v1
    scenes allowed 8 mm, where 6-object scenes had pairs that no grasp could separate).

    Version history:

    * v1: objects at least 2 cm apart (`FINGER_ROOM`): the scenes of protocol v2 (the published
      `declutter-*` protocols); `object_split` defaults to "test", as every CLI command does.
      Later, without a new version: the bin under the hand at home (`dreamgrasp_env.sim.bin`), where the
      object now lands instead of on the floor; the observations and the oracle's rows are unchanged.
    * v0: objects at least 8 mm apart (`GAP`, protocol v1 scenes) until protocol v2 changed the sampler
      under this id; since then `DreamGrasp/ShelfDeclutter-v0` makes v1's env and scenes with v0's default
      `object_split="train"` (so runs that name it still resume), and `gym.make` warns that it is out of date.
      The 8 mm scenes are no longer made.
    """

    task_name = "declutter"
    object_gap = FINGER_ROOM

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._prev_removed = 0

    def _action_space(self) -> spaces.Dict:
        return spaces.Dict({"grasp": pose_space()})

    def _parse_action(self, action: Any) -> tuple[np.ndarray, np.ndarray | None]:
        self._check_keys(action)
        return self._parse_pose(action, "grasp"), None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = super().reset(seed=seed, options=options)
        self._prev_removed = 0
        return obs, info

    def _evaluate(self, outcome: StepOutcome) -> tuple[float, bool, bool]:
        newly = len(self.removed) - self._prev_removed
        self._prev_removed = len(self.removed)
        all_gone = len(self.removed) == len(self.objects)
        terminated = outcome.collision or all_gone
        return float(newly), terminated, all_gone and not outcome.collision


class TargetRetrievalEnv(ShelfEnv):
    """Carry a designated target out of the shelf; it stands at the back, hidden behind obstacles.

    Action: `Dict(mode=Discrete(2), grasp=Box(7), place=Box(7))`. `grasp` and `place` are poses
    [x, y, z, qx, qy, qz, qw] (world frame, quaternion xyzw, normalised by the env) of
    `panda_grasptarget` (between the fingertips, z = approach). `mode` is an `ActionMode`:
    `PLACE` (0) puts the grasped object down with the gripper at `place` (inside the shelf the
    hand goes in along its approach axis, elsewhere straight down from above);
    `CARRY_OUT` (1) carries it out to the bin beside the robot, and `place` is ignored.

    The target is named in `info["target"]` the way a person would name it (`dreamgrasp_env.envs.target`), in
    both obs modes: `point` = (view, u, v), a pixel of the target where it shows (u the column, v the row; the
    maximum of the distance transform of its visible mask in the view where that is largest, so inside what
    shows, never on an outline); `text` = "the <colour> <class>", the class its label and the colour the name of
    its material's RGB in `target.COLOUR_TABLE` (its texture's mean colour on the hard split), followed by
    "on the left", "on the right", "at the back" or "in front" only when another object shares class and
    colour. With `obs_mode="rgb+masks"` it also holds `id`, the target's instance id in the masks, and `label` (and
    `info["labels"]`, `info["instances"]` map ids to labels and library instances).

    With `obs_mode="rgb"` no simulator id, label map or instance name is in `info` at all: no `labels`,
    `instances` or `target["id"]` at reset; after a step `grasped` and `removed` are replaced by `held` (the
    gripper held an object) and `removed_count`, the contacts' sides carry no `id`, and `collision_bodies`
    and `detail` name an object by its label alone ("wine glass", not "object 2 (wine glass)").
    Metrics read the truth from the env instead: `target_id`, `last_grasped` (the instance the last step
    held), `instance_masks()`, `ground_truth()`.

    Reward 1 and termination when the target is out of the compartment without a collision; a collision
    terminates too. Truncates after `max_steps` (default 2 per object + 2).

    The sampler accepts a scene only when the geometric sweep test says every straight approach
    of the open gripper to the target hits an obstacle or the shelf, and some approach is free
    once the obstacles are gone (`blocking.is_retrieval_scene`).

    Version history:

    * v1: the target is named as a person would (`info["target"]`: `point`, `text`; `id` with masks only), and
      with `obs_mode="rgb"` no simulator id, label map or instance name is in `info`; `object_split` defaults
      to "test", as every CLI command does. The scenes (and the published `retrieval-*` protocols) are v0's.
      Later, without a new version: the bin under the hand at home (`dreamgrasp_env.sim.bin`), where the
      object now lands instead of on the floor; the observations and the oracle's rows are unchanged. And, on
      `object_split="hard"` only (easy scenes draw as before): objects on their side and narrow footprints
      turned across the shelf, as the declutter env's hard scenes, and the screen 6 cm from the side walls
      (`scene.SIDE_MARGIN`); the retrieval-4-hard scene files were written again.
    * v0: the target named by its simulator id (`info["target"] = {"id", "label"}`) in both obs modes;
      `object_split` defaulted to "train". `DreamGrasp/TargetRetrieval-v0` now makes v1's env with that
      default (so runs that name it still resume), and `gym.make` warns that it is out of date.
    """

    task_name = "retrieval"
    default_num_objects = 4
    min_objects = 3
    max_draws = 4 * MAX_DRAWS  # a hidden-but-visible target behind a screen with finger room is a rarer draw
    TARGET_MAX_RADIUS = 0.038  # fits the 0.08 m opening with room
    FINGER_ROOM = FINGER_ROOM  # footprint gap between objects, checked after the screen moves them
    MIN_TARGET_PIXELS = 50  # the target shows at least this many pixels in one view ...
    VISIBILITY_SIZE = 128  # ... rendered at this size whatever `image_size` is, so scenes do not depend on it

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.target_id: int | None = None
        if self.hard:  # objects on their side take more room: a screen with finger room is rarer still (241 draws)
            self.max_draws = 8 * MAX_DRAWS

    def _action_space(self) -> spaces.Dict:
        return spaces.Dict({"mode": spaces.Discrete(len(ActionMode)), "grasp": pose_space(), "place": pose_space()})

    def _check_options(self, options: dict | None) -> tuple[list[str] | None, PoseDraw | None]:
        if options and "pose" in options:  # refused before the base class builds or checks anything
            raise ValueError("reset options['pose']: a retrieval scene draws its own poses (the option is declutter's)")
        return super()._check_options(options)

    def _parse_action(self, action: Any) -> tuple[np.ndarray, np.ndarray | None]:
        self._check_keys(action)
        mode = self._parse_mode(action["mode"])
        grasp = self._parse_pose(action, "grasp")
        place = self._parse_pose(action, "place")
        return grasp, (place if mode == ActionMode.PLACE else None)

    @staticmethod
    def _parse_mode(value: Any) -> ActionMode:
        arr = np.asarray(value)
        choices = ", ".join(f"{m.value} ({m.name})" for m in ActionMode)
        if arr.shape != () or not np.issubdtype(arr.dtype, np.integer) or int(arr) not in {m.value for m in ActionMode}:
            raise ValueError(f"action['mode'] must be an integer ActionMode, one of {choices}; got {value!r}")
        return ActionMode(int(arr))

    def _sample_scene(self, rng: np.random.Generator, n: int) -> list[PlacedObject] | None:
        if self._requested:  # the first name is the target
            if len(self._requested) < self.min_objects:
                raise ValueError(f"reset options['objects']: a retrieval scene has at least {self.min_objects} objects")
            target, *obstacles = (self.library.asset(name) for name in self._requested)
        else:
            graspable = [nm for nm in self.object_pool if self.library.footprint_radius(nm) <= self.TARGET_MAX_RADIUS]
            target = self.library.asset(graspable[int(rng.integers(len(graspable)))])
            others = [nm for nm in self.object_pool if nm != target.spec.name]
            obstacles = choose_instances(rng, self.library, others, n - 1)
        assets = [target, *obstacles]
        style = self.hard_style = HardStyle() if self.hard else None
        if style is not None:  # as declutter's hard scenes: objects on their side, then turned (below)
            assets = lay_down(rng, self.library, assets, style)
        # Target at the back; the first obstacles in a screen in front of it, the rest anywhere in front.
        x_ranges = [(0.65, 0.9)] + [(0.0, 0.4)] * (n - 1)  # back, but within the arm's reach
        placements = sample_placements(rng, assets[:1], self.shelf, x_ranges[:1])
        if placements is None:
            return None
        ty = placements[0].xy[1]
        lo, hi = self.shelf.interior_bounds
        rest = sample_placements(rng, assets, self.shelf, x_ranges)
        if rest is None:
            return None
        # Screen: pull the obstacles' y towards the target so they stand between it and the opening. Hard scenes
        # keep the side walls as far as every scene sampler does (SIDE_MARGIN, room for the 0.21 m hand): at 1.5 cm
        # a pack stood 3.4 cm from the wall, where no grasp fits (retrieval-4-hard seeds 1012, 1016, 1026, the
        # oracle's largest failure row); the easy scenes keep 1.5 cm, which their published files pin.
        side = SIDE_MARGIN if self.hard else 0.015
        for k, pl in enumerate(rest[1:], start=1):
            spread = (k - (n - 1) / 2 - 0.5) * 0.09
            r = assets[k].footprint_radius
            pl.xy[1] = float(np.clip(ty + spread + rng.uniform(-0.02, 0.02), lo[1] + r + side, hi[1] - r - side))
        rest[0] = placements[0]
        radii = [a.footprint_radius for a in assets]
        for i in range(n):
            for j in range(i + 1, n):
                if np.linalg.norm(rest[i].xy - rest[j].xy) < radii[i] + radii[j] + self.FINGER_ROOM:
                    return None  # the screen left no finger's room between two footprints
        if style is not None:  # narrow sides across the shelf, mugs' handles to a camera
            turn_handles(rng, assets, rest, self.cameras, style)
        objects = build_scene(self.sim.client, self.shelf, assets, rest, rng, self._textures(rng, n))
        gt = {o.instance_id: o for o in objects}
        c = self.sim.client
        meshes = {i: instance_truth(c, o.body, i, o.label, o.asset.spec.name, o.asset.mesh).mesh for i, o in gt.items()}
        if not is_retrieval_scene(meshes[1], [meshes[i] for i in meshes if i != 1], self.shelf):
            raise SceneRejected("target not blocked, or not retrievable once cleared")
        if max(self._visible_pixels(gt[1].body)) < self.MIN_TARGET_PIXELS:
            raise SceneRejected("the target is hidden in both views: no perception could find it")
        self.target_id = 1
        return objects

    def _visible_pixels(self, body: int) -> list[int]:
        """Pixels of `body` in each camera at `VISIBILITY_SIZE`."""
        size = self.VISIBILITY_SIZE
        views = [render(self.sim.client, cam.with_size(size, size)) for cam in self.cameras]
        return [int(np.count_nonzero(v.body_ids == body)) for v in views]

    def _reset_info(self) -> dict:
        info = super()._reset_info()
        self.last_grasped = None
        self.target_prompt = self._describe_target()
        if self.obs_mode == "rgb":
            del info["labels"], info["instances"]
        info["target"] = self._target_info()
        return info

    def _target_info(self) -> dict:
        """`info["target"]`: point and text, and the id only where the masks carry ids."""
        with_ids = {"id": self.target_id, "label": self.objects[self.target_id].label}
        return dict(self.target_prompt) | (with_ids if self.obs_mode == "rgb+masks" else {})

    def instance_masks(self) -> np.ndarray:
        """[V,H,W] uint8 instance ids per pixel of the observation's views, whatever `obs_mode` (metrics only)."""
        body_to_id = {o.body: i for i, o in self.objects.items() if i not in self.removed}
        out = []
        for cam in self.cameras:
            ids = render(self.sim.client, cam, lighting=self.lighting).body_ids
            m = np.zeros(ids.shape, dtype=np.uint8)
            for body, i in body_to_id.items():
                m[ids == body] = i
            out.append(m)
        return np.stack(out)

    def _describe_target(self) -> dict:
        """The target's point and text (`dreamgrasp_env.envs.target`), from the scene as it was reset."""
        from dreamgrasp_env.envs import target as naming

        masks = self.instance_masks()
        point = naming.target_point(masks == self.target_id)
        c = self.sim.client
        textures = (self.hard_style.textures if self.hard_style is not None else []) or []
        colours, xy = {}, {}
        for i, o in self.objects.items():
            rgb = o.color[:3]
            if i - 1 < len(textures):  # a printed object: its texture's mean colour
                from PIL import Image

                rgb = np.asarray(Image.open(textures[i - 1]).convert("RGB"), dtype=float).reshape(-1, 3).mean(0) / 255
            colours[i] = naming.colour_name(rgb)
            xy[i] = np.asarray(c.getBasePositionAndOrientation(o.body)[0][:2])
        labels = {i: o.label for i, o in self.objects.items()}
        return {
            "point": None if point is None else [int(x) for x in point],
            "text": naming.describe(self.target_id, labels, colours, xy),
        }

    def _evaluate(self, outcome: StepOutcome) -> tuple[float, bool, bool]:
        target_out = self.target_id in self.removed
        success = target_out and not outcome.collision
        terminated = outcome.collision or target_out
        return float(success), terminated, success

    def _step_info(self, outcome: StepOutcome, success: bool) -> dict:
        info = super()._step_info(outcome, success)
        self.last_grasped = info["grasped"]
        info["target"] = self._target_info()
        if self.obs_mode == "rgb":  # nothing that names an instance by its simulator id
            info["held"] = info.pop("grasped") is not None
            info["removed_count"] = len(info.pop("removed"))
            info["contacts"] = [{**c, "a": _without_id(c["a"]), "b": _without_id(c["b"])} for c in info["contacts"]]
            info["collision_bodies"] = [
                tuple(_OBJECT_NAME.sub(r"\1", n) for n in pair) for pair in info["collision_bodies"]
            ]
            info["detail"] = _OBJECT_NAME.sub(r"\1", info["detail"] or "")
        return info


_OBJECT_NAME = re.compile(r"object \d+ \(([^()]*)\)")  # the sim's body name "object 2 (wine glass)"


def _without_id(side: dict) -> dict:
    return {k: v for k, v in side.items() if k != "id"}
