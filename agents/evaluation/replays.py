"""What an episode folder keeps so that a report can show a failure again: per decision the 3D scene the agent
decided in (`decision_NN.glb`: its belief, the truth, the shelf, the gripper at the chosen grasp, the bodies the
step collided with in red) and, for a failed episode, `failure.gif`: the third-person camera during its last step.

The animation is re-simulated, not recorded: recording frames inside every step (the env's `render_substeps`)
costs every episode about a third-person render per frame whether it fails or not (a 2.6 s step took 9.5 s with a
frame every 48 physics steps), while a failed episode can be replayed exactly: the env's physics depend only on the
seed and the actions (a fresh world every reset), and the episode keeps its actions unrounded (`actions` in
episode.json). The replay renders a frame every `REPLAY_SUBSTEPS` physics steps in a second env and checks that its
last step ends as the episode's did (`replay` in episode.json says whether it matched).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from agents.evaluation.pictures import save_step

GIF_WIDTH = 256  # px
GIF_FRAMES = 16  # the last frames of the step (a collision stops the motion: they are the ones around it)
GIF_FPS = 4
REPLAY_SUBSTEPS = 60  # physics steps per animation frame (0.25 s at 240 Hz)
DECISION_FACES = 12000  # per decision_NN.glb (meshes simplified to it, as the page's viewer would)
COLLISION_COLOUR = (255, 0, 0)  # the bodies of the step's forbidden contacts
GRIPPER_COLOUR = (0, 0, 255)
SHELF_COLOUR = (150, 156, 168)
TRUTH_COLOUR = (190, 190, 120)
GIF_NAME = "failure.gif"
EPISODES_DIR = "episodes"  # an eval run folder's per-episode folders


def episode_folder(root: Path, objects: int, seed: int) -> Path:
    """Where eval keeps one episode's pictures, decision scenes and episode.json: `<root>/<n>obj_seed<s>`."""
    return Path(root) / f"{int(objects)}obj_seed{int(seed)}"


def _hulls_of(scene, labels: dict) -> dict[int, tuple[str, trimesh.Trimesh]]:
    """id -> (label, hull) from a SceneEstimate, or from a dict id -> mesh (a user's agent's `belief()`; labelled
    from `labels`, the env's)."""
    if scene is None:
        return {}
    if isinstance(scene, dict):
        return {int(i): (str(labels.get(i, i)), m) for i, m in scene.items() if isinstance(m, trimesh.Trimesh)}
    return {int(i): (inst.label, inst.hull) for i, inst in getattr(scene, "instances", {}).items()}


class BeliefTracker:
    """The agent's belief at each decision, without asking the planners for it: an agent (or a user's inner agent)
    with `belief()` says it; else the last scene its perception returned when it perceived for this decision, else
    what it predicted before it (RetrievalAgent's `predicted`), else its last perception. Instances the env removed
    are left out (the declutter plan drops them from its scene as it picks them)."""

    def __init__(self, agent) -> None:
        self.agent, self.perceived, self.count = agent, None, 0
        self._count0, self._predicted = 0, None
        perception = getattr(agent, "perception", None)
        perceive = getattr(perception, "perceive", None)
        if callable(perceive):

            def recording(*args, **kwargs):
                scene = perceive(*args, **kwargs)
                self.perceived, self.count = scene, self.count + 1
                return scene

            try:
                perception.perceive = recording
            except AttributeError:  # a perception with __slots__: no belief from it
                pass

    def before_act(self) -> None:
        self._count0, self._predicted = self.count, getattr(self.agent, "predicted", None)

    def belief(self, removed: list[int], labels: dict) -> dict[int, tuple[str, trimesh.Trimesh]]:
        own = getattr(self.agent, "belief", None) or getattr(getattr(self.agent, "inner", None), "belief", None)
        if callable(own):
            scene = own()
        elif self.count > self._count0 or self._predicted is None:
            scene = self.perceived
        else:
            scene = self._predicted
        return {i: v for i, v in _hulls_of(scene, labels).items() if i not in set(removed)}


def collided(contacts: list[dict]) -> tuple[set[int], set[str]]:
    """The objects (instance ids) and the fixed bodies (shelf parts as "board", "side_table") in a step's
    forbidden contacts."""
    objects, fixed = set(), set()
    for c in contacts or []:
        for side in (c.get("a") or {}, c.get("b") or {}):
            if side.get("kind") == "object" and side.get("id") is not None:
                objects.add(int(side["id"]))
            elif side.get("kind") in ("shelf", "fixture"):
                fixed.add(str(side.get("label") or "").removeprefix("shelf/"))
    return objects, fixed


def gripper_mesh(grasp: np.ndarray, width: float | None = None) -> trimesh.Trimesh:
    """The Panda hand's convex pieces (fingers open to `width`, the approach opening by default) at the grasp."""
    from agents.gripper import MAX_OPENING, gripper_pieces
    from dreamgrasp_env.utils.transforms import vector_to_pose

    pieces = [trimesh.convex.convex_hull(p) for p in gripper_pieces(MAX_OPENING if width is None else width)]
    mesh = trimesh.util.concatenate(pieces)
    mesh.apply_transform(vector_to_pose(np.asarray(grasp, dtype=float)))
    return mesh


def decision_meshes(
    belief: dict[int, tuple[str, trimesh.Trimesh]],
    truth: dict[int, tuple[str, trimesh.Trimesh]],
    shelf: dict | None,
    grasp: np.ndarray | None,
    contacts: list[dict],
    target: int | None = None,
):
    """The 3D scene of one decision as `ViewerMesh`es in four groups: belief (hulls, instance colours), truth
    (hidden at first), shelf, gripper; what the step collided with in `COLLISION_COLOUR`."""
    from dreamgrasp_env.sim.shelf import ShelfGeometry
    from recon.report import ViewerMesh, instance_colour

    hit_objects, hit_fixed = collided(contacts)

    def tag(i: int, label: str) -> str:
        return f"{i} {label}" + (" (target)" if i == target else "") + (" (collided)" if i in hit_objects else "")

    meshes = [
        ViewerMesh(tag(i, label), m, COLLISION_COLOUR if i in hit_objects else instance_colour(i), "belief")
        for i, (label, m) in sorted(belief.items())
        if len(m.faces)
    ]
    meshes += [
        ViewerMesh(tag(i, label), m, COLLISION_COLOUR if i in hit_objects else TRUTH_COLOUR, "truth", False)
        for i, (label, m) in sorted(truth.items())
    ]
    if shelf:
        for box in ShelfGeometry.from_dict(shelf).boxes:
            hit = box.name in hit_fixed
            name = box.name + (" (collided)" if hit else "")
            meshes.append(ViewerMesh(name, box.mesh(), COLLISION_COLOUR if hit else SHELF_COLOUR, "shelf"))
    if grasp is not None:
        meshes.append(ViewerMesh("gripper at the grasp", gripper_mesh(grasp), GRIPPER_COLOUR, "gripper"))
    return meshes


class EpisodeRecorder:
    """The pictures and decision scenes of an episode with a folder: `stepNN_views.png` are the views step NN was
    decided from (its grasp and the target drawn), `stepNN_third_person.png` the scene then, `decision_NN.glb` its
    3D scene (written at the decision, so that a step the time limit stopped has one too, and again once the step's
    contacts are known when it had any); the last NN is the scene after the last step."""

    def __init__(self, out: Path, env, agent) -> None:
        self.out, self.env, self.beliefs = out, env, BeliefTracker(agent)
        self._pending: dict | None = None

    def before_act(self, k: int, obs: dict) -> None:
        """The views step `k` decides from, as they are (step 0's were saved at reset), and its third-person frame."""
        self.beliefs.before_act()
        if k > 0:
            save_step(self.out, k, obs, self.env.render(), None)

    def after_act(self, k: int, obs: dict, info: dict, action: dict) -> None:
        """The views with the chosen grasp and the target, and what the decision's 3D scene needs."""
        target = info.get("target")
        save_step(self.out, k, obs, None, action["grasp"], target)
        truth = self.env.unwrapped.ground_truth().instances
        self._pending = {
            "belief": self.beliefs.belief(list(info.get("removed") or []), info.get("labels") or {}),
            "truth": {i: (t.label, t.mesh) for i, t in truth.items()},
            "shelf": info.get("shelf"),
            "grasp": np.asarray(action["grasp"], dtype=float),
            "target": None if not target else target.get("id"),
        }
        self._write(k, [])

    def after_step(self, k: int, step_info: dict) -> None:
        if self._pending is not None and step_info.get("contacts"):
            self._write(k, step_info["contacts"])  # the collided bodies in red
        self._pending = None

    def _write(self, k: int, contacts: list[dict]) -> None:
        from recon.report import viewer_meshes, write_glb

        meshes = decision_meshes(**self._pending, contacts=contacts)
        write_glb(self.out / f"decision_{k:02d}.glb", viewer_meshes(meshes, DECISION_FACES))


def replay_failure(spec, image_size: int, actions: list[dict], expected: dict | None, out: Path) -> dict:
    """Re-simulate the episode from its seed and `actions` in a second env, rendering the third-person camera every
    `REPLAY_SUBSTEPS` physics steps of the last action, into `out/failure.gif`; what it found, for episode.json."""
    if not actions:
        return {"gif": None, "why": "no step was executed"}
    env = spec.make_env(image_size, "rgb_array", REPLAY_SUBSTEPS)  # an EpisodeSpec
    try:
        env.reset(seed=spec.seed)
        for a in actions[:-1]:
            env.step(env_action(a))
        before = env.render()
        *_, info = env.step(env_action(actions[-1]))
        frames = [before, *env.unwrapped.substep_frames, env.render()]
    finally:
        env.close()
    keys = ("reason", "phase", "detail", "removed")  # what episode.json's steps log of the outcome
    same = None if expected is None else all(info.get(k) == expected.get(k) for k in keys)
    save_gif(out / GIF_NAME, frames[-GIF_FRAMES:])
    return {
        "gif": GIF_NAME,
        "step": len(actions) - 1,
        "frames": min(len(frames), GIF_FRAMES),
        "every_physics_steps": REPLAY_SUBSTEPS,
        "matches": same,  # None: the episode stopped inside that step (its time limit), nothing to compare
        "replayed": {k: info.get(k) for k in (*keys, "collision")},
    }


def save_gif(path: Path, frames: list[np.ndarray]) -> Path:
    """Frames as a looping GIF `GIF_WIDTH` px wide (the last frame held a little longer)."""
    from PIL import Image

    images = []
    for f in frames:
        img = Image.fromarray(np.asarray(f, dtype=np.uint8)[..., :3])
        h = max(1, round(img.height * GIF_WIDTH / img.width))
        images.append(img.resize((GIF_WIDTH, h), Image.BILINEAR).quantize(128, dither=Image.Dither.NONE))
    durations = [1000 // GIF_FPS] * (len(images) - 1) + [1500]
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(path, save_all=True, append_images=images[1:], duration=durations, loop=0, optimize=True)
    return path


def exact_action(action: dict) -> dict:
    """An action as JSON lists of its exact values (float32 to Python floats and back is exact)."""
    return {k: np.asarray(v).tolist() for k, v in action.items()}


def env_action(stored: dict) -> dict:
    """An action of episode.json (`exact_action`'s lists) as the env takes it: poses as float32, a retrieval action's
    `mode` as the integer it was (as float32 the env refuses it, and every retrieval replay failed so)."""
    return {k: int(v) if k == "mode" else np.asarray(v, dtype=np.float32) for k, v in stored.items()}


def read_log(folder: Path) -> dict:
    path = folder / "episode.json"
    return json.loads(path.read_text()) if path.is_file() else {}
