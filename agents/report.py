"""`index.html` for an `eval` run folder and a `recon-bench` run folder, opened from the file system.

The pages use `recon.report`'s parts (embedded pictures, tables, the three.js mesh viewer). An eval page has
the success table, the plot, the failure tables, a replay of each failed episode (at most `MAX_REPLAYS`; the rest
linked) and every episode's row with a link to its folder. A replay is made of what the episode saved in its folder
(`agents.evaluation.replays`): the third-person animation of its last step (failure.gif), the views that step was
decided from with its grasp and the target drawn (stepNN_views.png), and its 3D scene (decision_NN.glb: the agent's
belief, the truth, the shelf, the gripper at the grasp, what it collided with in red). Run folders without
episode folders show the first failed episode's ground truth at reset instead.

A recon-bench page has the Table 1 layout, the failed scenes, every scene's row, the depth pictures and, per
picture scene, the predicted instance meshes beside the true ones in 3D (`pictures/<preset>_<n>obj_seed<s>.glb`,
written by `recon.report.write_comparison_glb`).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from agents.evaluation.replays import EPISODES_DIR, episode_folder, read_log
from agents.evaluation.rows import Failure, counted
from agents.evaluation.run_folder import atomic_write
from recon.report import (
    ViewerMesh,
    array_image_html,
    esc,
    image_html,
    instance_colour,
    load_meshes_glb,
    masks_rgb,
    page_html,
    table_html,
    viewer_html,
)


def _rows(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _json(path: Path) -> dict:
    return json.loads(path.read_text()) if path.is_file() else {}


def _short(text: str, n: int = 110) -> str:
    return text if len(text) <= n else text[: n - 1] + "…"


def scene_at_reset(env_id: str, objects: int, seed: int, split: str) -> tuple[list[ViewerMesh], np.ndarray]:
    """An episode's first scene (one env reset): the ground-truth meshes coloured by instance id, and one picture of
    the two input views above their instance masks."""
    import gymnasium as gym

    import dreamgrasp_env  # noqa: F401

    env = gym.make(env_id, num_objects=objects, image_size=128, object_split=split)
    try:
        obs, _ = env.reset(seed=seed)
        gt = env.unwrapped.ground_truth()
    finally:
        env.close()
    meshes = [ViewerMesh(f"{i} {t.label}", t.mesh, instance_colour(i), "ground truth") for i, t in gt.instances.items()]
    views = np.concatenate(list(obs["rgb"]), axis=1)
    if "masks" in obs:
        views = np.concatenate([views, np.concatenate([masks_rgb(m) for m in obs["masks"]], axis=1)], axis=0)
    return meshes, views


MAX_REPLAYS = 10  # failed episodes replayed on an eval page (3D views: a page has at most 16 WebGL contexts)


def _views_html(path: Path, caption: str, width: int = 512) -> str:
    """A step's two views (a PNG) embedded at `width` px whatever the camera's size (small cameras scaled up)."""
    return image_html(path, caption, width)


def _episode_name(r: dict) -> str:
    return f"{r['objects']} objects, seed {r['seed']}"


def _replay(out: Path, r: dict, j: int) -> list[str]:
    """One episode (a failed one, or the first when none failed): its last step's animation, the views it was
    decided from, its 3D scene."""
    folder = episode_folder(out / EPISODES_DIR, int(r["objects"]), int(r["seed"]))
    rel = folder.relative_to(out).as_posix()
    state = "succeeded" if r.get("success") == "True" else r.get("failure") or "failed"
    head = [
        f"<h3>{esc(_episode_name(r))}: {esc(state)}</h3>",
        f'<p>{esc(_short(r.get("reason", ""), 200))} (<a href="{esc(rel)}/">its folder</a>)</p>',
    ]
    log = read_log(folder)
    if not log:
        return [*head, '<p class="note">No episode folder (run before eval kept them).</p>']
    steps = log.get("steps", [])
    replay = log.get("replay") or {}
    # The failing step: the replayed one (the last executed, or the one a time limit stopped), else the last executed
    # (a no-plan stop comes after it).
    k = int(replay.get("step", len(steps) - 1))
    if r.get("success") == "True":
        what = ""
    elif replay.get("gif"):
        said = {
            True: "it ended as in the episode",
            False: "it did NOT end as in the episode",
            None: "the episode stopped inside it: nothing to compare",
        }
        what = (
            f"step {replay.get('step', k) + 1} re-simulated from the seed and the actions, a frame every "
            f"{replay.get('every_physics_steps')} physics steps ({said[replay.get('matches')]})"
        )
    else:
        what = f"no animation: {replay.get('why', 'none saved')}"
    pictures = [image_html(folder / str(replay.get("gif") or "failure.gif"), what)] if what else []
    if k >= 0:
        pictures.append(
            _views_html(
                folder / f"step{k:02d}_views.png",
                f"step {k + 1}: the views it was decided from, the grasp (red circle, yellow approach axis)"
                + (" and the target (cyan ring)" if "Retrieval" in r.get("env", "") else "")
                + " drawn",
            )
        )
    if (
        len(steps) == k + 1
        and (folder / f"step{k + 1:02d}_views.png").is_file()
        and r.get("failure") == Failure.NO_PLAN.value
    ):
        pictures.append(_views_html(folder / f"step{k + 1:02d}_views.png", "the views it found no plan in"))
    elif k < 0:
        pictures.append(_views_html(folder / "step00_views.png", "the views at reset (no step was executed)"))
    parts = [*head, '<div class="replay">' + "".join(pictures) + "</div>"]
    glb = folder / f"decision_{k:02d}.glb"
    if k >= 0 and glb.is_file():
        parts.append(
            viewer_html(
                f"replay{j}",
                load_meshes_glb(glb),
                width=640,
                height=400,
                caption=f"step {k + 1} in 3D: the agent's belief (hulls), the truth (hidden at first), the shelf and "
                "the gripper at the chosen grasp; what the step collided with in red",
                glb_file=f"{rel}/{glb.name}",
            )
        )
    return parts


def _replays(out: Path, rows: list[dict]) -> list[str]:
    failed = [r for r in rows if r["success"] != "True"]
    sections = ["<h2>Failure replays</h2>"]
    if not failed:
        note = '<p class="note">None: every episode succeeded. The first episode\'s last step:</p>'
        return [*sections, note, *_replay(out, rows[0], 0)]
    for j, r in enumerate(failed[:MAX_REPLAYS]):
        sections += _replay(out, r, j)
    rest = failed[MAX_REPLAYS:]
    if rest:
        links = ", ".join(_folder_link(out, r) for r in rest)
        sections.append(f"<p>{len(rest)} more failed episodes, not replayed here: {links}.</p>")
    return sections


def _folder_link(out: Path, r: dict) -> str:
    rel = episode_folder(out / EPISODES_DIR, int(r["objects"]), int(r["seed"])).relative_to(out).as_posix()
    return f'<a href="{esc(rel)}/">{esc(_episode_name(r))}</a>'


def _failure_tables(groups: list[dict]) -> list[str]:
    """Per (env, object count): how many episodes failed, and the failure table by kind, detail and phase."""
    sections = ["<h2>Failures</h2>"]
    for g in groups:
        failed = g["episodes"] - g["successes"]
        sections.append(
            f"<p>{esc(g['env'].split('/')[-1])}, {counted(g['objects'], 'object')}: {failed} of {g['episodes']} "
            "episodes failed.</p>"
        )
        if g.get("failure_table"):
            sections.append(
                table_html(
                    ["failure", "detail", "phase", "episodes", "share"],
                    [[f["failure"], f["detail"], f["phase"], f["episodes"], f["fraction"]] for f in g["failure_table"]],
                    3,
                )
            )
    return sections


def _scene_at_reset_section(rows: list[dict], config: dict) -> list[str]:
    """For a run folder without episode folders: the first failed (else first) episode's scene at reset."""
    pick = next((r for r in rows if r["success"] != "True"), rows[0])
    views = None
    try:
        meshes, views = scene_at_reset(
            pick["env"], int(pick["objects"]), int(pick["seed"]), config.get("object_split", "test")
        )
    except Exception as error:  # noqa: BLE001 - the page still shows the rest
        meshes, why = [], f"the scene could not be rebuilt ({type(error).__name__}: {error})"
    else:
        why = f"{pick['env'].split('/')[-1]}, {counted(pick['objects'], 'object')}, seed {pick['seed']}"
    state = "succeeded" if pick["success"] == "True" else f"failed: {pick['failure']}"
    sections = [
        "<h2>A scene in 3D</h2>",
        viewer_html("eval3d", meshes, caption=f"ground truth at reset, {why} ({state})"),
    ]
    if views is not None:
        sections.append(array_image_html(views, "its two input views (128 px) and their instance masks"))
    return sections


def write_eval_report(out: str | Path, scene: bool = True) -> Path:
    """`out/index.html` for an eval run folder (config.json, episodes.csv, summary.json, success_rate.png).

    With `scene`, a replay of each failed episode from its folder under `episodes/` (at most `MAX_REPLAYS`); a run
    folder without them shows the ground-truth scene of the first failed episode (else the first one)."""
    out = Path(out)
    config, summary, rows = _json(out / "config.json"), _json(out / "summary.json"), _rows(out / "episodes.csv")
    groups = summary.get("rows", [])
    head = ["env", "objects", "episodes", "success rate", "95% CI", "mean steps", "plan s / decision median", "p90"]
    table = [
        [
            g["env"].split("/")[-1],
            g["objects"],
            g["episodes"],
            g["success_rate"],
            f"[{g['ci95_low']:.2f}, {g['ci95_high']:.2f}]",
            g["mean_steps"],
            g.get("plan_s_per_decision_median"),
            g.get("plan_s_per_decision_p90"),
        ]
        for g in groups
    ]
    sections = [
        "<h2>Success</h2>",
        table_html(head, table),
        image_html(out / "success_rate.png", "success rate with Wilson 95% intervals"),
    ]
    sections += _failure_tables(groups)
    has_folders = (out / EPISODES_DIR).is_dir()
    if scene and rows and has_folders:
        sections += _replays(out, rows)
    elif scene and rows:
        sections += _scene_at_reset_section(rows, config)
    keys = ["objects", "seed", "success", "steps", "collisions", "failure", "reason", "planning_s", "execution_s"]
    sections += [
        "<h2>Episodes</h2>",
        table_html(
            keys,
            [[_short(r.get(k, "")) if k == "reason" else _num(r.get(k, "")) for k in keys] for r in rows],
            0,
            [r.get("success") != "True" for r in rows],
        ),
    ]
    if has_folders:
        sections.append(
            '<p class="note">Each episode\'s folder (stepNN_views.png: the views step NN was decided from; '
            "decision_NN.glb: its 3D scene; episode.json; failure.gif for a failure): "
            + ", ".join(_folder_link(out, r) for r in rows)
            + ".</p>"
        )
    settings = [[k, json.dumps(v) if isinstance(v, dict | list) else v] for k, v in config.items()]
    sections += ["<h2>Run</h2>", table_html(["setting", "value"], settings, 2)]
    title = f"eval {config.get('env', '?')}, agent {config.get('agent', '?')}"
    meta = (
        f'{len(rows)} episodes in {esc(out.resolve())}; files: <a href="episodes.csv">episodes.csv</a>, '
        '<a href="summary.md">summary.md</a>, <a href="summary.json">summary.json</a>'
    )
    return atomic_write(out / "index.html", page_html(title, meta, sections))


def write_bench_report(out: str | Path) -> Path:
    """`out/index.html` for a recon-bench run folder (config.json, scenes.csv, summary.json, pictures/)."""
    out = Path(out)
    from agents.evaluation.bench.rows import read_rows

    config, data, rows = _json(out / "config.json"), _json(out / "summary.json"), read_rows(out / "scenes.csv")
    keys = [
        k
        for k in (
            "scene_rel_0.05",
            "scene_rel_0.10",
            "scene_rel_0.20",
            "inst_rel_0.05",
            "inst_rel_0.10",
            "inst_rel_0.20",
            "iou",
        )
    ]
    extra = sorted({k for v in data.values() if isinstance(v, dict) for k in v if k.startswith(("chamfer", "f_"))})
    head = [
        "method / source",
        "scenes",
        "scene δ0.05",
        "δ0.10",
        "δ0.20",
        "inst δ0.05",
        "δ0.10",
        "δ0.20",
        "mask IoU",
        *extra,
    ]
    table = [
        [name, v.get("scenes"), *[v.get(k, float("nan")) for k in keys], *[v.get(k, float("nan")) for k in extra]]
        for name, v in data.items()
        if isinstance(v, dict) and "scenes" in v
    ]
    from agents.evaluation.bench.tables import PAPER_ROWS

    table += [[name, 80, *vals, *["-"] * len(extra)] for name, vals in PAPER_ROWS.items()]
    sections = [
        "<h2>Recognition metrics (means over scenes)</h2>",
        table_html(head, table),
        '<p class="note">Depth accuracy: share of pixels (where the truth or the prediction has an object) '
        "with |d - d_gt| / d_gt < δ, over 80 cameras on a 1.5 m sphere; the paper's rows for reference.</p>",
    ]
    sections += _bench_failures(rows) + _bench_pictures(out / "pictures")
    cols = ["objects", "seed", "source", *keys, "instances", "lost", "recon_s"]
    sections += ["<h2>Scenes</h2>", table_html(cols, [[_num(r.get(k, "")) for k in cols] for r in rows], 3)]
    title = f"recon-bench {config.get('preset', '?')}"
    meta = (
        f"{len({(r['objects'], r['seed']) for r in rows})} scenes in {esc(out.resolve())}; files: "
        '<a href="scenes.csv">scenes.csv</a>, <a href="summary.md">summary.md</a>, '
        '<a href="summary.json">summary.json</a>'
    )
    return atomic_write(out / "index.html", page_html(title, meta, sections))


def _bench_failures(rows: list[dict]) -> list[str]:
    """The failed scenes, and the scenes that lost an instance or scored none."""
    from agents.evaluation.bench.rows import is_failed

    failed = [r for r in rows if is_failed(r) or r.get("error") or r.get("lost") not in ("", "0", None)]
    sections = ["<h2>Failures</h2>"]
    if failed:
        sections.append(
            table_html(
                ["objects", "seed", "source", "instances", "lost", "error"],
                [
                    [
                        r["objects"],
                        r["seed"],
                        r.get("source") or "-",
                        r.get("instances"),
                        r.get("lost"),
                        _short(r.get("error") or ""),
                    ]
                    for r in failed
                ],
                3,
            )
        )
    else:
        sections.append('<p class="note">None: every scene scored, no instance lost.</p>')
    return sections


def _bench_pictures(pictures: Path) -> list[str]:
    """Per picture scene: the predicted and true meshes in 3D above its depth picture; pictures without meshes."""
    sections = []
    for glb in sorted(pictures.glob("*.glb")) if pictures.is_dir() else []:
        meshes = load_meshes_glb(glb)
        sections += [
            f"<h2>{esc(glb.stem)}</h2>",
            viewer_html(
                f"v{abs(hash(glb.stem)) % 10**8}",
                meshes,
                caption="predicted instance meshes (colour by predicted id); tick ground truth to see the true meshes",
            ),
            image_html(
                glb.with_suffix(".png"),
                "ground-truth vs predicted depth, error and instance masks from four of the 80 cameras",
            ),
        ]
    shown = {g.stem for g in pictures.glob("*.glb")} if pictures.is_dir() else set()
    for png in sorted(pictures.glob("*.png")) if pictures.is_dir() else []:
        if png.stem not in shown:
            sections += [f"<h2>{esc(png.stem)}</h2>", image_html(png)]
    return sections


def _num(x: str):
    try:
        v = float(x)
    except (TypeError, ValueError):
        return x
    return v if np.isfinite(v) and not float(v).is_integer() else x
