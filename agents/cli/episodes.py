"""`dreamgrasp demo` (one seeded episode of each env) and `dreamgrasp rollout` (one episode, pictures, video)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from agents.cli.common import (
    AGENT_HELP,
    ENV_DEFAULT,
    SPLIT_HELP,
    VIDEO_HINT,
    Subcommand,
    add_target_options,
    check_agent,
    check_env,
    check_objects,
    target_choice,
)


def add_demo(add: Subcommand) -> None:
    demo = add(
        "demo",
        [
            "dreamgrasp demo --out runs/demo",
            "dreamgrasp demo --agent oracle --objects 2 --image-size 128 --out runs/demo-oracle",
        ],
        cmd_demo,
        help="one seeded episode of each env with the DreamGrasp agent, pictures, a summary",
    )
    demo.add_argument("--agent", default="dreamgrasp", help=AGENT_HELP)
    demo.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    demo.add_argument("--seed", type=int, default=2, help="declutter seed (a scene the DreamGrasp agent clears)")
    demo.add_argument("--retrieval-seed", type=int, default=1, help="retrieval seed (seed 2's target is hidden)")
    demo.add_argument("--objects", type=int, default=4, help="objects per scene")
    demo.add_argument("--image-size", type=int, default=256, help="camera image size, pixels")


def cmd_demo(args) -> int:
    import dreamgrasp_env
    from agents.evaluation.episode import EpisodeSpec, run_episode

    check_agent(args, args.agent)
    for env_id in dreamgrasp_env.LATEST_ENV_IDS:
        check_objects(args, env_id, args.objects)
    for env_id in dreamgrasp_env.LATEST_ENV_IDS:
        out = args.out / env_id.split("/")[1]
        seed = args.retrieval_seed if "Retrieval" in env_id else args.seed
        row = run_episode(EpisodeSpec(env_id, args.agent, args.objects, seed), out, args.image_size, progress=True)
        print(
            f"{env_id}: success={row['success']} steps={row['steps']} reason={row['reason'] or '-'} "
            f"planning {row['planning_s']:.1f} s, execution {row['execution_s']:.1f} s"
        )
    print(f"pictures and episode.json per env in {args.out.resolve()}", file=sys.stderr)
    return 0


def add_rollout(add: Subcommand) -> None:
    ro = add(
        "rollout",
        [
            "dreamgrasp rollout --objects 2 --seed 0 --out runs/rollout",
            "dreamgrasp rollout --env DreamGrasp/TargetRetrieval-v1 --agent recon:cgc_fast --out runs/rollout-cgc",
            "dreamgrasp rollout --objects 2 --video --out runs/rollout-video",
        ],
        cmd_rollout,
        help="one episode: a PNG per step, a JSON log and (--video) an MP4",
    )
    ro.add_argument("--env", default=ENV_DEFAULT, help="env id")
    ro.add_argument("--agent", default="oracle", help=AGENT_HELP)
    ro.add_argument("--seed", type=int, default=0, help="episode seed")
    ro.add_argument("--objects", type=int, default=4, help="objects per scene")
    ro.add_argument("--split", default="test", help=SPLIT_HELP)
    ro.add_argument("--out", type=Path, required=True, help="output folder")
    ro.add_argument(
        "--video",
        action="store_true",
        help="also write rollout-episode-0.mp4 (third-person, the arm moving; needs the video extra)",
    )
    ro.add_argument("--video-substeps", type=int, default=24, help="physics steps per video frame (240 Hz physics)")
    ro.add_argument("--target", default=None, help="retrieval: name the target in words instead ('the red cup')")
    ro.add_argument("--target-point", default=None, help="retrieval: name it by a pixel VIEW,U,V (u column, v row)")
    add_target_options(ro)


def cmd_rollout(args) -> int:
    from agents.evaluation.episode import EpisodeSpec, run_episode

    check_env(args, args.env)
    check_objects(args, args.env, args.objects)
    check_agent(args, args.agent)
    substeps = 0
    if args.video:
        if args.video_substeps < 1:
            args.subparser.error(f"--video-substeps: must be at least 1, got {args.video_substeps}")
        try:
            import moviepy  # noqa: F401 - what Gymnasium's RecordVideo writes with
        except ImportError:
            args.subparser.error(VIDEO_HINT)
        substeps = args.video_substeps
    target = _rollout_target(args)
    target_by, clip = target_choice(args, args.env, "rgb+masks")
    _check_prompt_fits(args, target)
    spec = EpisodeSpec(args.env, args.agent, args.objects, args.seed, args.split)
    spec.target_by, spec.clip_weights = target_by, clip
    row = run_episode(spec, args.out, progress=True, video_substeps=substeps, target=target)
    print(json.dumps(row, indent=2))
    print(f"pictures and episode.json in {args.out.resolve()}", file=sys.stderr)
    if substeps:
        print(f"video: {(args.out / 'rollout-episode-0.mp4').resolve()}", file=sys.stderr)
    return 0 if row["success"] or not row["reason"].startswith("error") else 1


def _rollout_target(args) -> dict | None:
    """The prompt `--target` / `--target-point` give in place of the env's (None: the env's own)."""
    from agents.evaluation.evaluate import task_of

    if args.target is None and args.target_point is None:
        return None
    if task_of(args.env) != "retrieval":
        args.subparser.error(f"--target, --target-point: only for a retrieval env, not {args.env}")
    prompt: dict = {}
    if args.target_point is not None:
        try:
            view, u, v = (int(x) for x in args.target_point.split(","))
        except ValueError:
            args.subparser.error(f"--target-point: write VIEW,U,V (three integers), got {args.target_point!r}")
        if view not in (0, 1) or not (0 <= u < 256 and 0 <= v < 256):
            args.subparser.error(f"--target-point: view 0 or 1, u and v in 0..255 (256 px), got {args.target_point}")
        prompt["point"] = [view, u, v]
    if args.target is not None:
        prompt["text"] = args.target
    return prompt


def _check_prompt_fits(args, target: dict | None) -> None:
    """--target-by against the prompt --target / --target-point give (the env's own has a pixel, words and an id)."""
    if target is None or args.target_by is None:
        return
    if args.target_by == "id":
        args.subparser.error("--target-by: id needs the env's prompt; --target and --target-point give no simulator id")
    if args.target_by == "point" and "point" not in target:
        args.subparser.error("--target-by: point needs --target-point (--target gives words only)")
    if args.target_by in ("text", "clip") and "text" not in target:
        args.subparser.error(f"--target-by: {args.target_by} needs --target (--target-point gives a pixel only)")
