"""The `dreamgrasp` command line.

`dreamgrasp demo` runs one seeded episode of each env with the DreamGrasp agent (built-in prior, CPU-fast
preset: no weights, no GPU) and saves the views
(grasps drawn), third-person frames and a JSON log; `rollout` runs one episode; `eval` runs many
seeded episodes on a backend (serial, process, ray) and writes CSV rows, a summary and a plot.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np


def _versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for pkg in ("dreamgrasp", "gymnasium", "pybullet", "numpy", "trimesh", "coacd", "python-fcl", "ruckig", "torch"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = "missing"
    return out


def _eval(args) -> int:
    import csv

    from tqdm import tqdm

    import dreamgrasp_env
    from agents.rollout import ROW_FIELDS, EpisodeSpec, check_agent_name, read_rows, run_specs, summarize

    if args.env not in dreamgrasp_env.ENV_IDS:
        raise SystemExit(f"unknown env {args.env!r}; known: {', '.join(dreamgrasp_env.ENV_IDS)}")
    try:
        check_agent_name(args.agent)
    except ValueError as error:
        raise SystemExit(str(error)) from None
    if args.episodes < 1 or not args.objects:
        raise SystemExit("need at least one episode and one object count")
    if args.image_size is None:
        args.image_size = 64 if args.agent == "oracle" else 256
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    config = {
        "env": args.env,
        "agent": args.agent,
        "object_split": args.split,
        "image_size": args.image_size,
        "versions": _versions(),
    }
    cfg_path, csv_path = out / "config.json", out / "episodes.csv"
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        same = all(old.get(k) == config[k] for k in ("env", "agent", "object_split", "image_size"))
        if not same and not args.overwrite:
            raise SystemExit(
                f"{out} holds results of another run ({old.get('env')}, {old.get('agent')}); "
                "use --overwrite or another --out"
            )
        if args.overwrite:
            csv_path.unlink(missing_ok=True)
    cfg_path.write_text(json.dumps(config, indent=2))
    done = {(int(r["objects"]), int(r["seed"])) for r in read_rows(csv_path)}
    specs = [
        EpisodeSpec(args.env, args.agent, n, args.seed0 + i, args.split)
        for n in args.objects
        for i in range(args.episodes)
        if (n, args.seed0 + i) not in done
    ]
    if done:
        print(f"resuming: {len(done)} episodes already in {csv_path}, {len(specs)} to run")
    new_file = not csv_path.exists()
    with csv_path.open("a", newline="") as f, tqdm(total=len(specs), desc=f"{args.env} {args.agent}") as bar:
        writer = csv.DictWriter(f, fieldnames=ROW_FIELDS, extrasaction="ignore")
        if new_file:
            writer.writeheader()

        def on_row(row: dict) -> None:
            writer.writerow(row)
            f.flush()
            bar.update(1)

        t = time.perf_counter()
        run_specs(specs, args.backend, args.workers, args.image_size, on_row)
    rows = sorted(read_rows(csv_path), key=lambda r: (int(r["objects"]), int(r["seed"])))
    summary = summarize(rows)
    md = [
        "| objects | episodes | success rate | 95% CI | mean steps | planning s / decision | failures |",
        "|---|---|---|---|---|---|---|",
    ]
    for s_ in summary:
        md.append(
            f"| {s_['objects']} | {s_['episodes']} | {s_['success_rate']:.2f} | "
            f"[{s_['ci95_low']:.2f}, {s_['ci95_high']:.2f}] | {s_['mean_steps']:.1f} | "
            f"{s_['mean_plan_s_per_decision']:.2f} | {s_['failure_reasons']} |"
        )
    table = "\n".join(md)
    print(table)
    (out / "summary.md").write_text(f"# {args.env}, agent {args.agent}, split {args.split}\n\n{table}\n")
    (out / "summary.json").write_text(
        json.dumps({"config": config, "rows": summary, "wall_s": time.perf_counter() - t}, indent=2)
    )
    _plot(summary, out / "success_rate.png", f"{args.env} ({args.agent})")
    print(f"results in {out.resolve()}")
    return 0


def _plot(summary: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [s["objects"] for s in summary]
    y = [s["success_rate"] for s in summary]
    err = [[s["success_rate"] - s["ci95_low"] for s in summary], [s["ci95_high"] - s["success_rate"] for s in summary]]
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    ax.errorbar(x, y, yerr=err, marker="o", capsize=4)
    ax.set(xlabel="objects", ylabel="success rate", ylim=(0, 1.05), title=title, xticks=x)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _reconstruct(args) -> int:
    from recon.coarse import ReconDiverged
    from recon.config import load_preset
    from recon.io import read_views_folder
    from recon.pipeline import reconstruct
    from recon.views import ReconInputError

    try:
        config = load_preset(args.preset, {"seed": args.seed} if args.seed is not None else None)
        views, labels, workspace = read_views_folder(args.input)
    except (ReconInputError, FileNotFoundError, KeyError, TypeError) as error:
        raise SystemExit(f"dreamgrasp reconstruct: {error}") from None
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
    result.save(args.out, overwrite=args.overwrite)
    for inst in result.instances:
        state = "LOST" if inst.lost else f"{len(inst.mesh.vertices)} mesh vertices"
        print(f"instance {inst.id} ({inst.label}): {len(inst.gaussians)} Gaussians, {state}")
    t = result.timings
    print(f"backend {result.backend} on {result.device}, guidance {result.guidance}; "
          f"coarse {t['coarse']:.1f} s, total {t['total']:.1f} s")  # fmt: skip
    print(f"wrote {args.out.resolve()} (gaussians.ply, instances/, scene.obj, summary.json, views.png)")
    return 0


def _capture(args) -> int:
    import gymnasium as gym

    import dreamgrasp_env
    from recon.io import write_views_folder

    if args.env not in dreamgrasp_env.ENV_IDS:
        raise SystemExit(f"unknown env {args.env!r}; known: {', '.join(dreamgrasp_env.ENV_IDS)}")
    env = gym.make(args.env, num_objects=args.objects, image_size=args.image_size, object_split=args.split)
    try:
        obs, info = env.reset(seed=args.seed)
        lower, upper = np.asarray(info["shelf"]["interior_bounds"], dtype=float)  # the shelf's free inner space
        write_views_folder(args.out, obs["rgb"], obs["masks"], obs["intrinsic_cv"], obs["cam2world"],
                           info["labels"], {"lower": lower, "upper": upper})  # fmt: skip
    finally:
        env.close()
    print(f"wrote {len(obs['rgb'])} views of {args.env} seed {args.seed} to {args.out.resolve()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="dreamgrasp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="one seeded episode of each env with the DreamGrasp agent, pictures, a summary")
    demo.add_argument("--agent", default="dreamgrasp", help="oracle, cgc, zero123star, dreamgrasp or recon:<preset>")
    demo.add_argument("--out", type=Path, default=Path("runs/demo"))
    demo.add_argument("--seed", type=int, default=2)  # a declutter scene the DreamGrasp agent clears (see README)
    demo.add_argument("--retrieval-seed", type=int, default=1)  # seed 2's target is hidden in both views
    demo.add_argument("--objects", type=int, default=4)
    demo.add_argument("--image-size", type=int, default=256)
    ro = sub.add_parser("rollout", help="one episode: a PNG per step and a JSON log")
    ro.add_argument("--env", required=True)
    ro.add_argument("--agent", default="oracle")
    ro.add_argument("--seed", type=int, default=0)
    ro.add_argument("--objects", type=int, default=4)
    ro.add_argument("--split", default="test")
    ro.add_argument("--out", type=Path, required=True)
    ev = sub.add_parser("eval", help="many seeded episodes: CSV rows, summary table, plot")
    ev.add_argument("--env", required=True)
    ev.add_argument("--agent", default="oracle")
    ev.add_argument("--objects", type=int, nargs="+", default=[2, 4])
    ev.add_argument("--episodes", type=int, default=20)
    ev.add_argument("--seed0", type=int, default=0)
    ev.add_argument("--split", default="test")
    ev.add_argument("--image-size", type=int, default=None, help="default: 64 for oracle, 256 for recon agents")
    ev.add_argument("--backend", choices=["serial", "process", "ray"], default="serial")
    ev.add_argument("--workers", type=int, default=2)
    ev.add_argument("--overwrite", action="store_true")
    ev.add_argument("--out", type=Path, required=True)
    rc = sub.add_parser(
        "reconstruct", help="recon from a views folder: Gaussians (PLY), instance meshes, summary, picture"
    )
    rc.add_argument("--input", type=Path, required=True, help="folder with cameras.json, labels.json, *_rgb/_mask.png")
    rc.add_argument("--preset", default="cgc_fast", help="a name under configs/recon/ or a YAML path")
    rc.add_argument("--seed", type=int, default=None)
    rc.add_argument("--out", type=Path, required=True)
    rc.add_argument("--overwrite", action="store_true")
    cap = sub.add_parser("capture", help="write an env observation as a views folder for `reconstruct`")
    cap.add_argument("--env", default="DreamGrasp/ShelfDeclutter-v0")
    cap.add_argument("--seed", type=int, default=0)
    cap.add_argument("--objects", type=int, default=4)
    cap.add_argument("--split", default="test")
    cap.add_argument("--image-size", type=int, default=256)
    cap.add_argument("--out", type=Path, required=True)
    rb = sub.add_parser("recon-bench", help="the paper's recognition benchmark: depth accuracy and mask IoU")
    rb.add_argument("--preset", required=True, help="a recon preset, or oracle / oracle_shifted (ruler checks)")
    rb.add_argument("--objects", type=int, nargs="+", default=[2, 3, 4, 5])
    rb.add_argument("--scenes", type=int, default=20)
    rb.add_argument("--image-size", type=int, default=128, help="novel-view render size")
    rb.add_argument("--pictures", type=int, default=1, help="scenes per object count with pictures")
    rb.add_argument("--overwrite", action="store_true")
    rb.add_argument("--out", type=Path, required=True)
    rc = sub.add_parser("recon-compare", help="recon-bench runs side by side, on the scenes they share")
    rc.add_argument("runs", type=Path, nargs="+", help="recon-bench output folders")
    rc.add_argument("--all", action="store_true", help="every scene of every run, not only the shared ones")
    rc.add_argument("--out", type=Path, help="also write the table here (Markdown) and a .json beside it")
    args = parser.parse_args(argv)
    if args.command == "recon-compare":
        from agents.recon_bench import compare_runs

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
    if args.command == "recon-bench":
        from agents.recon_bench import BenchSettings, run_bench

        try:
            settings = BenchSettings(image_size=args.image_size)
            table = run_bench(args.preset, args.objects, args.scenes, args.out, settings, args.pictures, args.overwrite)
        except ValueError as error:
            raise SystemExit(f"dreamgrasp recon-bench: {error}") from None
        print(table)
        print(f"rows in {args.out / 'scenes.csv'}, summary.md/json and pictures/ in {args.out.resolve()}")
        return 0
    if args.command == "reconstruct":
        return _reconstruct(args)
    if args.command == "capture":
        return _capture(args)
    if args.command == "demo":
        import dreamgrasp_env
        from agents.rollout import EpisodeSpec, check_agent_name, run_episode

        try:
            check_agent_name(args.agent)
        except ValueError as error:
            raise SystemExit(str(error)) from None
        for env_id in dreamgrasp_env.ENV_IDS:
            out = args.out / env_id.split("/")[1]
            seed = args.retrieval_seed if "Retrieval" in env_id else args.seed
            row = run_episode(EpisodeSpec(env_id, args.agent, args.objects, seed), out, args.image_size)
            print(
                f"{env_id}: success={row['success']} steps={row['steps']} reason={row['reason'] or '-'} "
                f"planning {row['planning_s']:.1f} s, execution {row['execution_s']:.1f} s"
            )
        print(f"pictures and episode.json per env in {args.out.resolve()}")
        return 0
    if args.command == "rollout":
        import dreamgrasp_env
        from agents.rollout import EpisodeSpec, run_episode

        if args.env not in dreamgrasp_env.ENV_IDS:
            raise SystemExit(f"unknown env {args.env!r}; known: {', '.join(dreamgrasp_env.ENV_IDS)}")
        row = run_episode(EpisodeSpec(args.env, args.agent, args.objects, args.seed, args.split), args.out)
        print(json.dumps(row, indent=2))
        print(f"pictures and episode.json in {args.out.resolve()}")
        return 0
    return _eval(args)


if __name__ == "__main__":
    sys.exit(main())
