"""The `dreamgrasp` command line.

`dreamgrasp demo` runs one seeded episode of each env with the DreamGrasp agent (built-in prior, CPU-fast
preset: no weights, no GPU) and saves the views (grasps drawn), third-person frames and a JSON log;
`rollout` runs one episode; `eval` runs many seeded episodes on a backend (serial, process, ray) and
writes CSV rows, a summary and a plot; `capture`, `reconstruct`, `recon-bench` and `recon-compare`
are the reconstruction side. Each subcommand is one function below, dispatched by argparse.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ENV_DEFAULT = "DreamGrasp/ShelfDeclutter-v0"
SET_HELP = (
    "recon config override (repeatable), e.g. --set coarse.iterations=200 --set guidance=builtin; keys and "
    "values are checked against the config's fields, types and ranges"
)


def _check_env(args, env_id: str) -> None:
    import dreamgrasp_env

    if env_id not in dreamgrasp_env.ENV_IDS:
        args.subparser.error(f"--env: unknown env {env_id!r}; known: {', '.join(dreamgrasp_env.ENV_IDS)}")


def _check_agent(args, name: str) -> None:
    from agents.registry import check_agent_name

    try:
        check_agent_name(name)
    except ValueError as error:
        args.subparser.error(f"--agent: {error}")


def _overrides(args) -> dict:
    """The `--set KEY=VALUE` items as nested config overrides; a bad key, type or range is one argparse line."""
    from recon.config import ConfigError, parse_overrides

    try:
        return parse_overrides(getattr(args, "set", None))
    except ConfigError as error:
        args.subparser.error(str(error))


def _resolved_preset(args, preset: str, overrides: dict):
    """load_preset(preset, overrides), every config error one argparse line naming the option."""
    from recon import load_preset
    from recon.config import ConfigError

    try:
        return load_preset(preset, overrides or None)
    except ConfigError as error:
        args.subparser.error(f"--set: {error}" if overrides else f"--preset: {error}")
    except (FileNotFoundError, ValueError) as error:
        args.subparser.error(f"--preset: {error}")


RUN_CONFIG = "recon_config.yaml"  # the resolved recon config that eval / recon-bench ran with, in the run folder


def _pin_config(args, config, out: Path) -> str:
    """A run with --set: the resolved config as preset `<preset>+set` in out/presets/ (on $DREAMGRASP_PRESET_PATH
    for this process and the workers it starts), so the episodes' agents and the scenes load it by name. A folder
    that holds a run with another resolved config is refused unless --overwrite, and a folder another run is
    writing is refused before the preset file is touched (its workers load that file). Returns the preset name."""
    import os

    import yaml

    from agents.evaluation.results import RunFolderBusy, RunLock
    from recon.config import PRESET_PATH_ENV, dump_config

    if out.is_dir():
        try:
            with RunLock(out):  # only a probe: the run takes the lock itself once it starts
                pass
        except RunFolderBusy as error:
            raise SystemExit(f"dreamgrasp {args.command}: {error}") from None

    name = f"{Path(config.name).stem}+set"
    config.name = name
    folder = (out / "presets").resolve()
    path = folder / f"{name}.yaml"
    if path.is_file() and not args.overwrite:
        old = yaml.safe_load(path.read_text()) or {}
        new = config.to_dict()
        differ = sorted(k for k in set(old) | set(new) if old.get(k) != new.get(k))
        if differ:
            args.subparser.error(
                f"--set: {out} holds a run with another recon config (differs in "
                f"{', '.join(differ)}); use --overwrite or another --out"
            )
    dump_config(config, path)
    os.environ[PRESET_PATH_ENV] = os.pathsep.join(p for p in (str(folder), os.environ.get(PRESET_PATH_ENV)) if p)
    return name


def _write_report(kind: str, out: Path) -> None:
    """index.html for a run folder; a report that fails is a warning, never a lost run."""
    import logging

    try:
        if kind == "recon":
            from recon.report import write_recon_report as write
        elif kind == "eval":
            from agents.report import write_eval_report as write
        else:
            from agents.report import write_bench_report as write
        page = write(out)
    except Exception as error:  # noqa: BLE001 - the results are on disk already
        logging.getLogger("agents.cli").warning("no report for %s: %s: %s", out, type(error).__name__, error)
        return
    print(f"report: {page.resolve()} (open it in a browser)", file=sys.stderr)


# `eval`'s scene options: a protocol fixes them all, so they are unset (argparse.SUPPRESS) unless given.
SPLIT_HELP = (
    "object split: train, test (= easy), hard (packs, flat bottles, mugs, objects on their side, "
    "textures, lighting by seed) or all (train and test)"
)
EVAL_SCENE_DEFAULTS = {"env": None, "objects": [2, 4], "episodes": 20, "seed0": 0, "split": "test"}


def cmd_eval(args) -> int:
    from agents.evaluation.evaluate import EvalSettings, RunFolderError, run_eval, summary_table
    from agents.evaluation.protocols import ProtocolError
    from agents.evaluation.results import RunFolderBusy
    from agents.registry import RECON_PREFIX, is_factory, preset_of

    given = [k for k in EVAL_SCENE_DEFAULTS if hasattr(args, k)]
    if args.protocol is not None and given:
        args.subparser.error(
            f"--{given[0].replace('_', '-')}: not allowed with --protocol (a protocol fixes the env, "
            "object count, seeds and split)"
        )
    if args.protocol is None and args.limit is not None:
        args.subparser.error("--limit: only with --protocol (its first K scenes); use --episodes otherwise")
    if args.protocol is None and not hasattr(args, "env"):
        args.subparser.error("the following arguments are required: --env (or --protocol)")
    _check_agent(args, args.agent)
    overrides = _overrides(args)
    recon_config = None
    if args.agent == "oracle" or is_factory(args.agent):
        if overrides:
            args.subparser.error(
                f"--set: agent {args.agent!r} has no recon config; --set is for recon agents "
                "(cgc, zero123star, dreamgrasp, recon:<preset>)"
            )
    else:
        recon_config = _resolved_preset(args, preset_of(args.agent), overrides)
    common = dict(
        image_size=args.image_size,
        backend=args.backend,
        workers=args.workers,
        overwrite=args.overwrite,
        time_limit_s=args.time_limit,
        progress=not args.quiet,
        obs_mode=args.obs_mode,
    )
    try:
        if args.protocol is not None:
            settings = EvalSettings.for_protocol(args.protocol, args.agent, args.out, args.limit, **common)
        else:
            scene = EVAL_SCENE_DEFAULTS | {k: getattr(args, k) for k in given}
            _check_env(args, scene["env"])
            settings = EvalSettings(agent=args.agent, out=args.out, **scene, **common)
        settings.check()
    except ValueError as error:
        named = str(error).startswith("--") or args.protocol is None  # get_protocol's error names no option
        args.subparser.error(str(error) if named else f"--protocol: {error}")
    if overrides:  # the episodes' agents load the resolved config from the run folder
        settings.agent = f"{RECON_PREFIX}{_pin_config(args, recon_config, args.out)}"
        settings.check()
    try:
        summary = run_eval(settings)
    except (RunFolderError, RunFolderBusy, ProtocolError) as error:
        raise SystemExit(f"dreamgrasp eval: {error}") from None
    if recon_config is not None:
        from recon.config import dump_config

        dump_config(recon_config, args.out / RUN_CONFIG)
    print(summary_table(summary))
    _write_report("eval", args.out)
    print(f"results in {args.out.resolve()}")
    return 0


def cmd_reconstruct(args) -> int:
    from agents import interrupt
    from recon import ReconDiverged, ReconInputError, reconstruct
    from recon.config import dump_config
    from recon.io import read_views_folder

    overrides = _overrides(args)
    if args.seed is not None:
        overrides["seed"] = args.seed
    config = _resolved_preset(args, args.preset, overrides)
    try:
        views, labels, workspace = read_views_folder(args.input)
    except ReconInputError as error:  # a bad views folder is bad input: one line, exit 2, nothing written
        args.subparser.error(f"--input: {error}")
    if (args.out / "summary.json").exists() and not args.overwrite:
        raise SystemExit(f"{args.out} already holds a reconstruction; pass --overwrite to replace it")
    try:
        result = reconstruct(views, labels, workspace, config)
    except ReconInputError as error:
        raise SystemExit(f"dreamgrasp reconstruct: {error}") from None
    except ReconDiverged as error:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "error.json").write_text(json.dumps({"error": str(error), "config": config.to_dict()}, indent=1))
        raise SystemExit(f"dreamgrasp reconstruct: {error}; nothing in {args.out} was replaced") from None
    try:
        with interrupt.deferred():  # the result is written whole: a stop asked for meanwhile comes after it
            result.save(args.out, overwrite=args.overwrite)
            dump_config(config, args.out / "config.yaml")
        for inst in result.instances:
            state = "LOST" if inst.lost else f"{len(inst.mesh.vertices)} mesh vertices"
            print(f"instance {inst.id} ({inst.label}): {len(inst.gaussians)} Gaussians, {state}")
        t = result.timings
        print(
            f"backend {result.backend} on {result.device}, guidance {result.guidance}; "
            f"coarse {t['coarse']:.1f} s, total {t['total']:.1f} s"
        )
        print(
            f"wrote {args.out.resolve()} (gaussians.ply, instances/, scene.obj, summary.json, config.yaml, "
            "views.png, index.html, scene.glb)"
        )
        _write_report("recon", args.out)
    except interrupt.Interrupted as stop:
        stop.progress = f"the reconstruction was written whole to {args.out} before it stopped (its report may not be)"
        raise
    return 0


def cmd_capture(args) -> int:
    import gymnasium as gym

    from recon.io import write_views_folder

    _check_env(args, args.env)
    try:
        env = gym.make(args.env, num_objects=args.objects, image_size=args.image_size, object_split=args.split)
    except ValueError as error:
        args.subparser.error(str(error))
    try:
        obs, info = env.reset(seed=args.seed)
        lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)  # the shelf's free inner space
        write_views_folder(
            args.out,
            obs["rgb"],
            obs["masks"],
            obs["intrinsic_cv"],
            obs["cam2world"],
            info["labels"],
            {"lower": lower, "upper": upper},
        )
    finally:
        env.close()
    print(f"wrote {len(obs['rgb'])} views of {args.env} seed {args.seed} to {args.out.resolve()}")
    return 0


def cmd_recon_bench(args) -> int:
    from agents.evaluation.recon_bench import PSEUDO_PRESETS, BenchSettings, run_bench
    from agents.evaluation.results import RunFolderBusy
    from recon.config import dump_config

    overrides = _overrides(args)
    preset, config = args.preset, None
    if preset in PSEUDO_PRESETS:
        if overrides:
            args.subparser.error(f"--set: {preset} is a ruler row (ground-truth meshes), it has no recon config")
    else:
        config = _resolved_preset(args, preset, overrides)
        if overrides:  # every scene reconstructs with the resolved config, a preset kept in the run folder
            preset = _pin_config(args, config, args.out)
    try:
        settings = BenchSettings(image_size=args.image_size, obs_mode=args.obs_mode, split=args.split, seed0=args.seed0)
        table = run_bench(preset, args.objects, args.scenes, args.out, settings, args.pictures, args.overwrite)
    except (ValueError, RunFolderBusy) as error:
        raise SystemExit(f"dreamgrasp recon-bench: {error}") from None
    if config is not None:
        dump_config(config, args.out / RUN_CONFIG)
    print(table)
    _write_report("bench", args.out)
    print(f"rows in {args.out / 'scenes.csv'}, summary.md/json and pictures/ in {args.out.resolve()}")
    return 0


def cmd_recon_compare(args) -> int:
    from agents.evaluation.recon_bench import compare_runs

    try:
        table, data = compare_runs(args.runs, common=not args.all)
    except ValueError as error:
        raise SystemExit(f"dreamgrasp recon-compare: {error}") from None
    print(table)
    if args.out:
        if args.out.exists():
            raise SystemExit(f"dreamgrasp recon-compare: {args.out} exists; name a new file")
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(table + "\n")
        args.out.with_suffix(".json").write_text(json.dumps(data, indent=1, default=list))
    return 0


def cmd_demo(args) -> int:
    import dreamgrasp_env
    from agents.evaluation.episode import EpisodeSpec, run_episode

    _check_agent(args, args.agent)
    for env_id in dreamgrasp_env.ENV_IDS:
        out = args.out / env_id.split("/")[1]
        seed = args.retrieval_seed if "Retrieval" in env_id else args.seed
        row = run_episode(EpisodeSpec(env_id, args.agent, args.objects, seed), out, args.image_size, progress=True)
        print(
            f"{env_id}: success={row['success']} steps={row['steps']} reason={row['reason'] or '-'} "
            f"planning {row['planning_s']:.1f} s, execution {row['execution_s']:.1f} s"
        )
    print(f"pictures and episode.json per env in {args.out.resolve()}", file=sys.stderr)
    return 0


def cmd_rollout(args) -> int:
    from agents.evaluation.episode import EpisodeSpec, run_episode

    _check_env(args, args.env)
    _check_agent(args, args.agent)
    substeps = 0
    if args.video:
        if args.video_substeps < 1:
            args.subparser.error(f"--video-substeps: must be at least 1, got {args.video_substeps}")
        try:
            import moviepy  # noqa: F401 - what Gymnasium's RecordVideo writes with
        except ImportError:
            args.subparser.error("--video needs moviepy: pip install 'dreamgrasp[video]'")
        substeps = args.video_substeps
    spec = EpisodeSpec(args.env, args.agent, args.objects, args.seed, args.split)
    row = run_episode(spec, args.out, progress=True, video_substeps=substeps, target=_rollout_target(args))
    print(json.dumps(row, indent=2))
    print(f"pictures and episode.json in {args.out.resolve()}", file=sys.stderr)
    if substeps:
        print(f"video: {(args.out / 'rollout-episode-0.mp4').resolve()}", file=sys.stderr)
    return 0 if row["success"] or not row["reason"].startswith("error") else 1


def _rollout_target(args) -> dict | None:
    """The prompt `--target` / `--target-point` give in place of the env's (None: the env's own)."""
    if args.target is None and args.target_point is None:
        return None
    if not args.env.endswith("TargetRetrieval-v0"):
        args.subparser.error("--target, --target-point: only for DreamGrasp/TargetRetrieval-v0")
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


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown on every option; description and epilog (the examples) kept line by line."""


def build_parser() -> argparse.ArgumentParser:
    fmt = _HelpFormatter
    parser = argparse.ArgumentParser(prog="dreamgrasp", description=__doc__.splitlines()[0], formatter_class=fmt)
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    verbosity = argparse.ArgumentParser(add_help=False)
    verbosity.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only, no progress bars")
    sub = parser.add_subparsers(dest="command", required=True)

    def add_parser(name: str, examples: list[str], **kw) -> argparse.ArgumentParser:
        """A subcommand: defaults in its help, copy-paste examples at its end, -v/-q, its own error()."""
        epilog = "examples:\n" + "\n".join(f"  {line}" for line in examples)
        p = sub.add_parser(name, formatter_class=fmt, parents=[verbosity], epilog=epilog, **kw)
        p.set_defaults(subparser=p)
        return p

    agent_help = "oracle, cgc, zero123star, dreamgrasp, recon:<preset>, or a factory my_pkg.my_module:make_agent"

    demo = add_parser(
        "demo",
        [
            "dreamgrasp demo --out runs/demo",
            "dreamgrasp demo --agent oracle --objects 2 --image-size 128 --out runs/demo-oracle",
        ],
        help="one seeded episode of each env with the DreamGrasp agent, pictures, a summary",
    )
    demo.add_argument("--agent", default="dreamgrasp", help=agent_help)
    demo.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    demo.add_argument("--seed", type=int, default=2, help="declutter seed (a scene the DreamGrasp agent clears)")
    demo.add_argument("--retrieval-seed", type=int, default=1, help="retrieval seed (seed 2's target is hidden)")
    demo.add_argument("--objects", type=int, default=4, help="objects per scene")
    demo.add_argument("--image-size", type=int, default=256, help="camera image size, pixels")
    demo.set_defaults(func=cmd_demo)

    ro = add_parser(
        "rollout",
        [
            "dreamgrasp rollout --env DreamGrasp/ShelfDeclutter-v0 --objects 2 --seed 0 --out runs/rollout",
            "dreamgrasp rollout --env DreamGrasp/TargetRetrieval-v0 --agent recon:cgc_fast --out runs/rollout-cgc",
            "dreamgrasp rollout --env DreamGrasp/ShelfDeclutter-v0 --objects 2 --video --out runs/rollout-video",
        ],
        help="one episode: a PNG per step, a JSON log and (--video) an MP4",
    )
    ro.add_argument("--env", required=True, help="env id")
    ro.add_argument("--agent", default="oracle", help=agent_help)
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
    ro.set_defaults(func=cmd_rollout)

    ev = add_parser(
        "eval",
        [
            "dreamgrasp eval --protocol declutter-2-dev --limit 5 --out runs/eval/declutter-2-dev",
            "dreamgrasp eval --env DreamGrasp/ShelfDeclutter-v0 --objects 2 4 --episodes 10 --out runs/eval/oracle",
            "dreamgrasp eval --protocol retrieval-4 --agent dreamgrasp --backend process --out runs/eval/r4",
        ],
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
    ev.add_argument("--agent", default="oracle", help=agent_help)
    ev.add_argument("--image-size", type=int, default=None, help="default: 64 for oracle, 256 for recon agents")
    ev.add_argument("--backend", choices=["serial", "process", "ray"], default="serial", help="where episodes run")
    ev.add_argument("--workers", type=int, default=2, help="worker processes (process and ray backends)")
    ev.add_argument("--time-limit", type=float, default=None, help="seconds per episode (none by default)")
    ev.add_argument("--overwrite", action="store_true", help="replace another run's results in --out")
    ev.add_argument("--out", type=Path, required=True, help="run folder (resumed when it holds this run)")
    ev.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    ev.set_defaults(func=cmd_eval)

    rc = add_parser(
        "reconstruct",
        [
            "dreamgrasp capture --objects 3 --seed 0 --out runs/views/seed0",
            "dreamgrasp reconstruct --input runs/views/seed0 --preset cgc_fast --out runs/recon/seed0",
            "dreamgrasp reconstruct --input runs/views/seed0 --preset dreamgrasp_builtin_fast "
            "--set coarse.iterations=200 --set prior.views=1 --out runs/recon/seed0-200it",
        ],
        help="recon from a views folder: Gaussians (PLY), instance meshes, summary, picture",
    )
    rc.add_argument("--input", type=Path, required=True, help="folder with cameras.json, labels.json, *_rgb/_mask.png")
    rc.add_argument("--preset", default="cgc_fast", help="a preset shipped with recon, or a YAML path")
    rc.add_argument("--seed", type=int, default=None, help="override the preset's seed")
    rc.add_argument("--out", type=Path, required=True, help="output folder")
    rc.add_argument("--overwrite", action="store_true", help="replace a reconstruction in --out")
    rc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    rc.set_defaults(func=cmd_reconstruct)

    cap = add_parser(
        "capture",
        [
            "dreamgrasp capture --objects 3 --seed 0 --out runs/views/seed0",
            "dreamgrasp capture --env DreamGrasp/TargetRetrieval-v0 --split train --image-size 128 --out runs/views/r1",
        ],
        help="write an env observation as a views folder",
    )
    cap.add_argument("--env", default=ENV_DEFAULT, help="env id")
    cap.add_argument("--seed", type=int, default=0, help="scene seed")
    cap.add_argument("--objects", type=int, default=4, help="objects per scene")
    cap.add_argument("--split", default="test", help=SPLIT_HELP)
    cap.add_argument("--image-size", type=int, default=256, help="camera image size, pixels")
    cap.add_argument("--out", type=Path, required=True, help="output folder")
    cap.set_defaults(func=cmd_capture)

    rb = add_parser(
        "recon-bench",
        [
            "dreamgrasp recon-bench --preset oracle --objects 2 --scenes 3 --out runs/bench/oracle",
            "dreamgrasp recon-bench --preset cgc_fast --scenes 5 --out runs/bench/cgc_fast",
            "dreamgrasp recon-bench --preset cgc_fast --set coarse.iterations=100 --scenes 2 "
            "--out runs/bench/cgc_100it",
        ],
        help="the paper's recognition benchmark: depth accuracy and mask IoU",
    )
    rb.add_argument(
        "--preset",
        required=True,
        help="a recon preset, or a ruler row: oracle, oracle_shifted, oracle_bbox_cylinders, visual_hull",
    )
    rb.add_argument("--objects", type=int, nargs="+", default=[2, 3, 4, 5], help="object counts")
    rb.add_argument("--scenes", type=int, default=20, help="scenes per object count")
    rb.add_argument("--seed0", type=int, default=0, help="first scene seed (scenes are seed0 .. seed0 + scenes - 1)")
    rb.add_argument("--image-size", type=int, default=128, help="novel-view render size")
    rb.add_argument(
        "--obs-mode",
        choices=["rgb+masks", "rgb"],
        default="rgb+masks",
        help="rgb: no simulator masks; the instances are segmented from the two images",
    )
    rb.add_argument(
        "--split",
        choices=["easy", "hard", "all", "train"],
        default="easy",
        help="easy: the test objects upright in plain colours (the numbers before the splits); hard: "
        "packs, flat bottles, mugs, objects on their side, textures and lighting by seed; "
        "all: both",
    )
    rb.add_argument("--pictures", type=int, default=1, help="scenes per object count (and split) with pictures")
    rb.add_argument("--overwrite", action="store_true", help="replace another run's results in --out")
    rb.add_argument("--out", type=Path, required=True, help="run folder (resumed when it holds this run)")
    rb.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    rb.set_defaults(func=cmd_recon_bench)

    cmp_ = add_parser(
        "recon-compare",
        [
            "dreamgrasp recon-compare runs/bench/oracle runs/bench/cgc_fast",
            "dreamgrasp recon-compare runs/bench/oracle runs/bench/cgc_fast --out runs/bench/compare.md",
        ],
        help="recon-bench runs side by side, on the scenes they share",
    )
    cmp_.add_argument("runs", type=Path, nargs="+", help="recon-bench output folders")
    cmp_.add_argument("--all", action="store_true", help="every scene of every run, not only the shared ones")
    cmp_.add_argument("--out", type=Path, help="also write the table here (Markdown) and a .json beside it")
    cmp_.set_defaults(func=cmd_recon_compare)
    return parser


def _version() -> str:
    import importlib.metadata as md

    try:
        return md.version("dreamgrasp")
    except md.PackageNotFoundError:
        return "unknown (not installed)"


# What an interrupted command says beside the signal, when the command itself did not say how far it got
# (eval and recon-bench count their rows): {out} is its --out.
STOP_NOTES = {
    "reconstruct": "nothing in {out} was replaced; run the same command to start again",
    "rollout": "the episode stopped; its pictures so far are in {out}",
    "demo": "the episode stopped; its pictures so far are in {out}",
    "capture": "the views in {out} may be incomplete; run the same command again",
}


def main(argv: list[str] | None = None) -> int:
    """Parse, run the subcommand, return its exit code. SIGINT and SIGTERM stop every command the same way
    (agents.interrupt): workers ended, files whole, lock released, one line on stderr, exit 130 or 143."""
    import logging

    from agents.interrupt import Interrupted, handling

    with handling():
        args = None
        try:
            args = build_parser().parse_args(argv)
            level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
            logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")
            return args.func(args)
        except Interrupted as stop:
            if stop.progress is None and args is not None and args.command in STOP_NOTES:
                stop.progress = STOP_NOTES[args.command].format(out=args.out)
            sys.stdout.flush()
            print(stop.report(), file=sys.stderr, flush=True)
            return stop.exit_code


if __name__ == "__main__":
    sys.exit(main())
