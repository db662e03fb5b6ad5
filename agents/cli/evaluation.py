"""`dreamgrasp eval`: many seeded episodes (or a published protocol's scenes) into a resumable run folder."""

from __future__ import annotations

import argparse
from pathlib import Path

from agents.cli.common import (
    AGENT_HELP,
    RUN_CONFIG,
    SET_HELP,
    SPLIT_HELP,
    Subcommand,
    add_target_options,
    check_agent,
    check_env,
    overrides,
    resolved_preset,
    write_report,
)

# `eval`'s scene options: a protocol fixes them all, so they are unset (argparse.SUPPRESS) unless given.
EVAL_SCENE_DEFAULTS = {"env": None, "objects": [2, 4], "episodes": 20, "seed0": 0, "split": "test"}


def add_eval(add: Subcommand) -> None:
    ev = add(
        "eval",
        [
            "dreamgrasp eval --protocol declutter-2-dev --limit 5 --out runs/eval/declutter-2-dev",
            "dreamgrasp eval --env DreamGrasp/ShelfDeclutter-v1 --objects 2 4 --episodes 10 --out runs/eval/oracle",
            "dreamgrasp eval --protocol retrieval-4 --agent dreamgrasp --backend process --out runs/eval/r4",
        ],
        cmd_eval,
        help="many seeded episodes: CSV rows, summary table, plot",
    )
    ev.add_argument(
        "--protocol",
        default=None,
        help="a published scene set: declutter-2/4/6, retrieval-4/6 "
        "(seeds 1000..1049; tune on the -dev variants, seeds 0..49); excludes the next five",
    )
    ev.add_argument("--limit", type=int, default=None, help="with --protocol: only its first K scenes")
    ev.add_argument("--env", default=argparse.SUPPRESS, help="env id (required unless --protocol)")
    d = EVAL_SCENE_DEFAULTS
    ev.add_argument(
        "--objects",
        type=int,
        nargs="+",
        default=argparse.SUPPRESS,
        help=f"object counts (default: {' '.join(map(str, d['objects']))})",
    )
    ev.add_argument(
        "--episodes",
        type=int,
        default=argparse.SUPPRESS,
        help=f"episodes (seeds) per object count (default: {d['episodes']})",
    )
    ev.add_argument("--seed0", type=int, default=argparse.SUPPRESS, help=f"first seed (default: {d['seed0']})")
    ev.add_argument(
        "--obs-mode",
        default="rgb+masks",
        choices=("rgb+masks", "rgb"),
        help="rgb: no simulator masks in the observation; recon agents segment the images",
    )
    ev.add_argument("--split", default=argparse.SUPPRESS, help=f"{SPLIT_HELP} (default: {d['split']})")
    ev.add_argument("--agent", default="oracle", help=AGENT_HELP)
    ev.add_argument("--image-size", type=int, default=None, help="default: 64 for oracle, 256 for recon agents")
    ev.add_argument("--backend", choices=["serial", "process", "ray"], default="serial", help="where episodes run")
    ev.add_argument("--workers", type=int, default=2, help="worker processes (process and ray backends)")
    ev.add_argument("--time-limit", type=float, default=None, help="seconds per episode (none by default)")
    ev.add_argument("--overwrite", action="store_true", help="replace another run's results in --out")
    ev.add_argument("--out", type=Path, required=True, help="run folder (resumed when it holds this run)")
    ev.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    add_target_options(ev)


def _check_scene_options(args, given: list[str]) -> None:
    if args.protocol is not None and given:
        args.subparser.error(
            f"--{given[0].replace('_', '-')}: not allowed with --protocol (a protocol fixes the env, "
            "object count, seeds and split)"
        )
    if args.protocol is None and args.limit is not None:
        args.subparser.error("--limit: only with --protocol (its first K scenes); use --episodes otherwise")
    if args.protocol is None and not hasattr(args, "env"):
        args.subparser.error("the following arguments are required: --env (or --protocol)")


def _recon_config(args, items: dict):
    """The resolved recon config of a recon agent (its workers get it in their EpisodeSpec), None otherwise."""
    from agents.registry import AgentSpec

    agent = AgentSpec.parse(args.agent)
    if agent.kind == "recon":
        return resolved_preset(args, agent.preset, items)
    if items:
        args.subparser.error(
            f"--set: agent {args.agent!r} has no recon config; --set is for recon agents "
            "(cgc, zero123star, dreamgrasp, recon:<preset>)"
        )
    return None


def _settings(args, given: list[str], recon_config, items: dict):
    from agents.evaluation.evaluate import EvalSettings

    common = dict(
        recon=recon_config,
        recon_overrides=items,
        image_size=args.image_size,
        backend=args.backend,
        workers=1 if args.backend == "serial" and args.workers >= 1 else args.workers,  # serial: this process
        overwrite=args.overwrite,
        time_limit_s=args.time_limit,
        progress=not args.quiet,
        obs_mode=args.obs_mode,
        target_by=args.target_by,
        clip_weights=str(args.clip_weights.resolve()) if args.clip_weights is not None else None,
    )
    try:
        if args.protocol is not None:
            settings = EvalSettings.for_protocol(args.protocol, args.agent, args.out, args.limit, **common)
        else:
            scene = EVAL_SCENE_DEFAULTS | {k: getattr(args, k) for k in given}
            check_env(args, scene["env"])
            settings = EvalSettings(agent=args.agent, out=args.out, **scene, **common)
        settings.check()
    except ValueError as error:
        named = str(error).startswith("--") or args.protocol is None  # get_protocol's error names no option
        args.subparser.error(str(error) if named else f"--protocol: {error}")
    return settings


def cmd_eval(args) -> int:
    from agents.evaluation.evaluate import run_eval, summary_table
    from agents.evaluation.protocols import ProtocolError
    from agents.evaluation.run_folder import RunFolderBusy, RunFolderError

    given = [k for k in EVAL_SCENE_DEFAULTS if hasattr(args, k)]
    _check_scene_options(args, given)
    check_agent(args, args.agent)
    items = overrides(args)
    recon_config = _recon_config(args, items)
    settings = _settings(args, given, recon_config, items)
    try:
        summary = run_eval(settings)
    except (RunFolderError, RunFolderBusy, ProtocolError) as error:
        raise SystemExit(f"dreamgrasp eval: {error}") from None
    if recon_config is not None:
        from recon.config import dump_config

        dump_config(recon_config, args.out / RUN_CONFIG)
    print(summary_table(summary))
    write_report("eval", args.out)
    print(f"results in {args.out.resolve()}")
    return 0
