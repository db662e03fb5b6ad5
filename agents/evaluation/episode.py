"""One episode: env + agent, the step loop, one CSV row and (optionally) pictures and a JSON log.

Seeds are the episode identity: a row depends only on (env id, agent, objects, seed), so results
do not depend on order, worker count or backend.
"""

from __future__ import annotations

import dataclasses
import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agents.evaluation.pictures import save_step
from agents.evaluation.replays import EpisodeRecorder, exact_action, replay_failure
from agents.evaluation.rows import JSON_FIELDS, OUTCOME_FIELDS, ROW_FIELDS, TIMING_FIELDS, Failure, clean_outcome

if TYPE_CHECKING:
    from recon.config import ReconConfig

__all__ = [
    "JSON_FIELDS",
    "OUTCOME_FIELDS",
    "ROW_FIELDS",
    "TIMING_FIELDS",
    "Failure",
    "clean_outcome",
    "EpisodeSpec",
    "EpisodeTimeout",
    "empty_row",
    "failed_row",
    "run_episode",
]


def _progress_logger(spec: EpisodeSpec, on: bool):
    """A function that logs a line with the episode's elapsed seconds (INFO when on, else DEBUG)."""
    import logging

    log = logging.getLogger("agents.episode")
    level = logging.INFO if on else logging.DEBUG
    t0 = time.perf_counter()
    name = f"{spec.env_id.split('/')[-1]} seed {spec.seed}"

    def say(message: str) -> None:
        log.log(level, "%s [%.0f s] %s", name, time.perf_counter() - t0, message)

    return say


class EpisodeTimeout(Exception):
    """Raised inside an episode that ran past its time limit (the backends set the alarm)."""


@dataclass
class EpisodeSpec:
    """One episode, everything a worker needs to run it: picklable, so the process (spawn) and Ray backends send
    it as it is. `agent` is the agent's name (the rows' agent column); `recon`, for a recon agent, the resolved
    `ReconConfig` it reconstructs with (its preset with any `--set` overrides), None: the name's preset as it is.
    `target_by` (retrieval, built-in agents): how the agent resolves the env's prompt (`RetrievalConfig.target_by`;
    None: by obs mode), `clip_weights` the local CLIP folder `"clip"` loads."""

    env_id: str
    agent: str
    objects: int
    seed: int
    object_split: str = "test"
    obs_mode: str = "rgb+masks"  # "rgb": the agent sees the two images alone (its perception segments them)
    recon: ReconConfig | None = None
    target_by: str | None = None
    clip_weights: str | None = None

    def make_env(self, image_size: int, render_mode: str | None = None, render_substeps: int = 0):
        """This episode's env (its id, object count, split and obs mode), rendering as asked."""
        import gymnasium as gym

        import dreamgrasp_env  # noqa: F401

        return gym.make(
            self.env_id,
            num_objects=self.objects,
            object_split=self.object_split,
            obs_mode=self.obs_mode,
            image_size=image_size,
            render_mode=render_mode,
            **({"render_substeps": render_substeps} if render_substeps else {}),
        )


def empty_row(spec: EpisodeSpec) -> dict:
    """A row with every column; list cells hold JSON text already, so a row is the same in memory and on disk."""
    return {
        "env": spec.env_id,
        "agent": spec.agent,
        "objects": spec.objects,
        "seed": spec.seed,
        "success": False,
        "steps": 0,
        "collisions": 0,
        "reason": "",
        "planning_s": 0.0,
        "mean_plan_s": 0.0,
        "execution_s": 0.0,
        "sim_s": 0.0,
        "decisions": 0,
        "failure": "",
        "decision_s": "[]",
        **clean_outcome(),
        "target_resolved": "",
    }


def failed_row(spec: EpisodeSpec, failure: Failure, reason: str, error_type: str | None = None) -> dict:
    """The row of an episode that produced none itself (its worker died, say). Without `error_type`, the
    outcome columns are those an old row with this `reason` migrates to (callers that only have words)."""
    from agents.evaluation.results import outcome_from_text

    row = empty_row(spec) | {"failure": failure.value, "reason": reason}
    if error_type is None:
        return row | outcome_from_text(failure.value, reason)
    return row | {"error_type": error_type}


def collision_pairs(contacts: list[dict]) -> list[list[str]]:
    """`info["contacts"]` as the row's pairs: [body, body, phase], bodies named without instance ids (an object
    by its label) so that episodes that failed the same way group; sorted, unique."""

    def name(body: dict) -> str:
        return f"{body['label']}/{body['link']}" if body.get("link") else str(body["label"])

    return sorted({(name(c["a"]), name(c["b"]), c["phase"]) for c in contacts})  # type: ignore[return-value]


def run_episode(
    spec: EpisodeSpec,
    out: Path | None = None,
    image_size: int = 256,
    progress: bool = False,
    video_substeps: int = 0,
    target: dict | None = None,
) -> dict:
    """Run one episode; with `out`, save per-step pictures and a JSON log there. With `progress`, say
    what it is doing (perceiving and planning, executing step k) with the elapsed seconds, at INFO on
    the `agents.episode` logger (rollout and demo turn it on; eval has its own bar). With `out` and
    `video_substeps` N > 0, also `out/rollout-episode-0.mp4`: a third-person frame every N physics steps;
    with `out` and no video, a failed episode's last step is re-simulated into `out/failure.gif` (replays).
    `target` ({"point": [view, u, v]} and/or {"text": ...}) replaces the env's prompt for the agent (rollout's
    --target); success and `target_resolved` still refer to the env's own target."""
    from agents.agent import NoPlan
    from agents.registry import make_agent

    env = _make_env(spec, image_size, out, video_substeps)
    agent = None
    row = empty_row(spec)
    truth_masks = None
    seen: dict = {"wrong": "", "target_mask": None}  # what _play saw, kept when it raises
    log: dict = {"spec": dataclasses.asdict(spec), "steps": []}
    try:
        obs, info = env.reset(seed=spec.seed)
        log["labels"] = info.get("labels", {})  # obs_mode="rgb": the env names no instance
        truth_masks = _truth_masks(env)  # the simulator's ids of the reset views, for `target_resolved` only
        if target is not None and "target" in info:
            info = {**info, "target": dict(target)}  # the user's words or pixel, no id
        if out:
            save_step(out, 0, obs, env.render(), None)
        agent = make_agent(spec.agent, env, spec.seed, spec.recon, spec.target_by, spec.clip_weights)
        log["perception"] = agent.perception.name
        if progress and hasattr(agent.perception, "progress"):
            agent.perception.progress = True  # the reconstruction's own stage bars
        say = _progress_logger(spec, progress)
        log["planner_config"] = dataclasses.asdict(agent.config)
        try:
            _play(env, agent, obs, info, row, log, out, say, seen)
        except NoPlan as err:
            row.update(failure=Failure.NO_PLAN.value, stage=str(err.stage), lost=json.dumps(err.lost_kinds))
            row["reason"] = f"no plan: {err}"  # NoPlan's sentence, made from its stage, detail and lost instances
        if seen["wrong"] and not row["success"]:  # what followed (a lost target, a step limit) came of the wrong pick
            row.update(clean_outcome(), failure=Failure.WRONG_TARGET.value, reason=f"wrong target: {seen['wrong']}")
        if row["success"]:
            row.update(clean_outcome(), reason="", failure="")
        elif not row["failure"]:
            row["failure"] = Failure.UNKNOWN.value
    except EpisodeTimeout as err:
        row.update(clean_outcome(), failure=Failure.TIME_LIMIT.value, success=False, last_step=row["last_step"])
        row["reason"] = f"time limit: {err}"
    except Exception as err:  # recorded, not lost: the evaluation goes on
        row.update(clean_outcome(), failure=Failure.ERROR.value, last_step=row["last_step"])
        row["error_type"] = type(err).__name__
        row["reason"] = f"error: {row['error_type']}: {err}"
        log["traceback"] = traceback.format_exc()
    finally:
        target_id = getattr(env.unwrapped, "target_id", None)
        row["target_resolved"] = target_resolved(seen["target_mask"], truth_masks, target_id)
        _record_decisions(agent, row, log)
        if agent is not None:
            agent.close()
        env.close()
    if out:
        if not row["success"] and not video_substeps:
            log["replay"] = _replay(spec, image_size, log, out)
        (out / "episode.json").write_text(json.dumps(log, indent=2, default=_json_default))
    return row


def _make_env(spec: EpisodeSpec, image_size: int, out: Path | None, video_substeps: int):
    """The episode's env: rendering when pictures are saved, recorded to an MP4 with `video_substeps`."""
    env = spec.make_env(image_size, "rgb_array" if out else None, video_substeps if out else 0)
    if out and video_substeps:
        from dreamgrasp_env.wrappers import RecordVideo

        env = RecordVideo(env, str(out), episode_trigger=lambda _: True, name_prefix="rollout")
    return env


def _record_decisions(agent, row: dict, log: dict) -> None:
    """The agent's decisions (count, seconds each) into the row; them and its reconstruction's summary into the log."""
    decisions = [d.as_dict() for d in agent.decisions] if agent is not None else []
    row["decisions"] = len(decisions)
    row["mean_plan_s"] = float(np.mean([d["planning_time"] for d in decisions])) if decisions else 0.0
    row["decision_s"] = json.dumps([round(d["planning_time"], 3) for d in decisions])  # each decision's seconds
    log["decisions"] = decisions
    log["row"] = row
    recon_result = getattr(agent.perception, "last", None) if agent is not None else None
    if recon_result is not None:
        log["recon"] = {
            "timings_s": recon_result.timings,
            "backend": recon_result.backend,
            "guidance": recon_result.guidance,
            "gaussians": len(recon_result.model),
            "instances": [i.id for i in recon_result.instances if not i.lost],  # the observation's ids
        }


def _play(env, agent, obs: dict, info: dict, row: dict, log: dict, out: Path | None, say, seen: dict) -> None:
    """The agent's reset and its steps until the episode ends, into `row` and `log` (a NoPlan goes on up); `seen`
    gets the agent's target pixels at reset and what it carried out instead of the target (from the truth)."""
    t = time.perf_counter()
    say(f"perceiving ({agent.perception.name}) and planning")
    record = EpisodeRecorder(out, env, agent) if out else None  # before reset: it notes what perception returns
    agent.reset(obs, info)
    seen["target_mask"] = _target_mask(agent)
    row["planning_s"] += time.perf_counter() - t
    done = False
    while not done:
        if record:
            record.before_act(row["steps"], obs)
        t = time.perf_counter()
        action = agent.act(obs, info)  # info: reset's, updated by the last step's (its outcome)
        row["planning_s"] += time.perf_counter() - t
        k = row["steps"]  # decisions are numbered by step (declutter plans them all at reset)
        chosen = agent.decisions[k].instance_id if k < len(agent.decisions) else None
        say(f"step {k + 1}: executing the pick of object {chosen if chosen is not None else '?'}")
        if record:
            record.after_act(k, obs, info, action)  # the pictures of the observation the step was decided from
        log.setdefault("actions", []).append(exact_action(action))  # unrounded, for the replay
        t = time.perf_counter()
        obs, reward, terminated, truncated, step_info = env.step(action)
        info = {**info, **step_info}
        row["execution_s"] += time.perf_counter() - t
        outcome = step_info["detail"] or step_info["reason"] or "ok"
        out_now = step_info.get("removed", step_info.get("removed_count"))  # ids, or a count from RGB
        say(f"step {row['steps'] + 1}: {outcome}; removed {out_now}")
        seen["wrong"] = seen["wrong"] or carried_wrong_object(action, env)
        _score_step(row, step_info, terminated, truncated)
        logged = ("reason", "detail", "grasped", "removed", "held", "removed_count", "collision_bodies")
        log["steps"].append(
            {k: step_info[k] for k in (*logged, "phase", "contacts") if k in step_info}
            | {"action": {k: np.asarray(v).round(5).tolist() for k, v in action.items()}}
        )
        if record:
            record.after_step(k, step_info)
        done = terminated or truncated
    if record:
        record.before_act(row["steps"], obs)  # the scene after the last step


def _replay(spec: EpisodeSpec, image_size: int, log: dict, out: Path) -> dict:
    """The failed episode's last step again, into `out/failure.gif`; never fails the episode (words instead)."""
    actions = log.get("actions") or []
    expected = log["steps"][-1] if log["steps"] and len(log["steps"]) == len(actions) else None
    try:
        return replay_failure(spec, image_size, actions, expected, out)
    except Exception as err:  # noqa: BLE001 - an episode's row stands without its animation
        return {"gif": None, "why": f"the replay failed: {type(err).__name__}: {err}"}


def _score_step(row: dict, step_info: dict, terminated: bool, truncated: bool) -> None:
    """A step's outcome into the row: counts, success, and the failure it ended on (if it did)."""
    row["sim_s"] += step_info["sim_time"]
    row["steps"] += 1
    row["collisions"] += int(step_info["collision"])
    row["success"] = bool(step_info["is_success"])
    row.update(clean_outcome(), failure="", last_step=step_info["reason"] or "")
    row["reason"] = row["last_step"]
    if step_info["collision"]:
        pairs = [list(p) for p in collision_pairs(step_info["contacts"])]
        row.update(failure=Failure.COLLISION.value, phase=step_info["phase"], pairs=json.dumps(pairs))
        row["reason"] = f"collision: {step_info['detail']}"  # the executor's words, from its contacts
    if truncated and not terminated:
        row["failure"] = Failure.STEP_LIMIT.value
        row["reason"] = f"step limit ({row['last_step'] or 'ok'})"


def _truth_masks(env):
    """The simulator's instance masks of the views (a retrieval env's `instance_masks`), else None."""
    fn = getattr(env.unwrapped, "instance_masks", None)
    return fn() if callable(fn) else None


def _target_mask(agent):
    """[V,H,W] bool: the pixels the agent took for the target at reset (its `target_mask`), else None."""
    for a in (agent, getattr(agent, "inner", None)):
        mask = getattr(a, "target_mask", None)
        if mask is not None:
            return np.asarray(mask, dtype=bool)
    return None


def target_resolved(target_mask, truth_masks, target_id) -> str:
    """ "True" when the true instance under most of the agent's target pixels is the target, else "False"; ""
    where it cannot be scored (no target, no mask, or a mask of another shape)."""
    if target_mask is None or truth_masks is None or target_id is None:
        return ""
    target_mask, truth_masks = np.asarray(target_mask, dtype=bool), np.asarray(truth_masks)
    if target_mask.shape != truth_masks.shape:
        return ""
    under = truth_masks[target_mask]
    under = under[under > 0]
    if not len(under):
        return "False"
    return str(int(np.bincount(under).argmax()) == int(target_id))


def carried_wrong_object(action: dict, env) -> str:
    """After a retrieval step: words naming what the agent carried out instead of the target, or "" (it carried
    nothing out, or the target). From the simulator's truth (`last_grasped`, `removed`), never from `info`."""
    from dreamgrasp_env import ActionMode

    base = env.unwrapped
    target, held = getattr(base, "target_id", None), getattr(base, "last_grasped", None)
    if target is None or held is None or held == target or "mode" not in action:
        return ""
    if int(np.asarray(action["mode"])) != int(ActionMode.CARRY_OUT) or held not in base.removed:
        return ""
    prompt = getattr(base, "target_prompt", {}).get("text", "the target")
    return f"carried out the {base.objects[held].label}, not {prompt}"


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)
