"""The reconstruction side of `dreamgrasp`: `capture` (an env observation as a views folder), `reconstruct` (a views
folder into Gaussians, meshes and a report), `recon-bench` (the paper's recognition benchmark) and `recon-compare`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agents.cli.common import (
    ENV_DEFAULT,
    RUN_CONFIG,
    SET_HELP,
    SPLIT_HELP,
    Subcommand,
    check_env,
    overrides,
    resolved_preset,
    write_report,
)


def add_reconstruct(add: Subcommand) -> None:
    rc = add(
        "reconstruct",
        [
            "dreamgrasp capture --objects 3 --seed 0 --out runs/views/seed0",
            "dreamgrasp reconstruct --input runs/views/seed0 --preset cgc_fast --out runs/recon/seed0",
            "dreamgrasp reconstruct --input runs/views/seed0 --preset dreamgrasp_builtin_fast "
            "--set coarse.iterations=200 --set prior.views=1 --out runs/recon/seed0-200it",
        ],
        cmd_reconstruct,
        help="recon from a views folder: Gaussians (PLY), instance meshes, summary, picture",
    )
    rc.add_argument("--input", type=Path, required=True, help="folder with cameras.json, labels.json, *_rgb/_mask.png")
    rc.add_argument("--preset", default="cgc_fast", help="a preset shipped with recon, or a YAML path")
    rc.add_argument("--seed", type=int, default=None, help="override the preset's seed")
    rc.add_argument("--out", type=Path, required=True, help="output folder")
    rc.add_argument("--overwrite", action="store_true", help="replace a reconstruction in --out")
    rc.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)


def cmd_reconstruct(args) -> int:
    from agents import interrupt
    from recon import ReconDiverged, ReconInputError, reconstruct
    from recon.config import dump_config
    from recon.io import read_views_folder

    items = overrides(args)
    if args.seed is not None:
        items["seed"] = args.seed
    config = resolved_preset(args, args.preset, items)
    try:
        views, labels, workspace = read_views_folder(args.input)
    except ReconInputError as error:  # a bad views folder is bad input: one line, exit 2, nothing written
        args.subparser.error(f"--input: {error}")
    if (args.out / "summary.json").exists() and not args.overwrite:
        raise SystemExit(f"{args.out} already holds a reconstruction; pass --overwrite to replace it")
    try:
        result = reconstruct(views, labels, workspace, config, progress=not args.quiet)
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
        write_report("recon", args.out)
    except interrupt.Interrupted as stop:
        stop.progress = f"the reconstruction was written whole to {args.out} before it stopped (its report may not be)"
        raise
    return 0


def add_capture(add: Subcommand) -> None:
    cap = add(
        "capture",
        [
            "dreamgrasp capture --objects 3 --seed 0 --out runs/views/seed0",
            "dreamgrasp capture --env DreamGrasp/TargetRetrieval-v1 --split train --image-size 128 --out runs/views/r1",
        ],
        cmd_capture,
        help="write an env observation as a views folder",
    )
    cap.add_argument("--env", default=ENV_DEFAULT, help="env id")
    cap.add_argument("--seed", type=int, default=0, help="scene seed")
    cap.add_argument("--objects", type=int, default=4, help="objects per scene")
    cap.add_argument("--split", default="test", help=SPLIT_HELP)
    cap.add_argument("--image-size", type=int, default=256, help="camera image size, pixels")
    cap.add_argument("--out", type=Path, required=True, help="output folder")


def cmd_capture(args) -> int:
    import gymnasium as gym

    from recon.io import write_views_folder

    check_env(args, args.env)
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


def add_recon_bench(add: Subcommand) -> None:
    rb = add(
        "recon-bench",
        [
            "dreamgrasp recon-bench --preset oracle --objects 2 --scenes 3 --out runs/bench/oracle",
            "dreamgrasp recon-bench --preset cgc_fast --scenes 5 --out runs/bench/cgc_fast",
            "dreamgrasp recon-bench --preset cgc_fast --set coarse.iterations=100 --scenes 2 "
            "--out runs/bench/cgc_100it",
        ],
        cmd_recon_bench,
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


def set_label(config) -> str:
    """The rows' label of a recon-bench run with --set: `<preset>+set` (its config.json records the resolved config,
    and the run folder refuses a rerun whose config differs)."""
    return f"{Path(config.name).stem}+set"


def cmd_recon_bench(args) -> int:
    from agents.evaluation.recon_bench import PSEUDO_PRESETS, BenchSettings, run_bench
    from agents.evaluation.run_folder import RunFolderBusy
    from recon.config import dump_config

    items = overrides(args)
    preset, config = args.preset, None
    if preset in PSEUDO_PRESETS:
        if items:
            args.subparser.error(f"--set: {preset} is a ruler row (ground-truth meshes), it has no recon config")
    else:
        config = resolved_preset(args, preset, items)
        if items:  # every scene reconstructs with the resolved config; the rows' label says --set
            preset = set_label(config)
    try:
        settings = BenchSettings(image_size=args.image_size, obs_mode=args.obs_mode, split=args.split, seed0=args.seed0)
        table = run_bench(
            preset,
            args.objects,
            args.scenes,
            args.out,
            settings,
            args.pictures,
            args.overwrite,
            recon=config if items else None,
        )
    except (ValueError, RunFolderBusy) as error:
        raise SystemExit(f"dreamgrasp recon-bench: {error}") from None
    if config is not None:
        dump_config(config, args.out / RUN_CONFIG)
    print(table)
    write_report("bench", args.out)
    print(f"rows in {args.out / 'scenes.csv'}, summary.md/json and pictures/ in {args.out.resolve()}")
    return 0


def add_recon_compare(add: Subcommand) -> None:
    cmp_ = add(
        "recon-compare",
        [
            "dreamgrasp recon-compare runs/bench/oracle runs/bench/cgc_fast",
            "dreamgrasp recon-compare runs/bench/oracle runs/bench/cgc_fast --out runs/bench/compare.md",
        ],
        cmd_recon_compare,
        help="recon-bench runs side by side, on the scenes they share",
    )
    cmp_.add_argument("runs", type=Path, nargs="+", help="recon-bench output folders")
    cmp_.add_argument("--all", action="store_true", help="every scene of every run, not only the shared ones")
    cmp_.add_argument("--out", type=Path, help="also write the table here (Markdown) and a .json beside it")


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
