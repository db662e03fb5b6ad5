"""What the subcommands share: the option helps, the checks that turn a bad value into one argparse line, the
subparser factory (defaults shown, examples at the end, -v/-q) and the run-folder report."""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Callable
from pathlib import Path

ENV_DEFAULT = "DreamGrasp/ShelfDeclutter-v1"
SET_HELP = (
    "recon config override (repeatable), e.g. --set coarse.iterations=200 --set guidance=builtin; keys and "
    "values are checked against the config's fields, types and ranges"
)
SPLIT_HELP = (
    "object split: train, test (= easy), hard (packs, flat bottles, mugs, objects on their side, "
    "textures, lighting by seed) or all (train and test)"
)
AGENT_HELP = "oracle, cgc, zero123star, dreamgrasp, recon:<preset>, or a factory my_pkg.my_module:make_agent"
RUN_CONFIG = "recon_config.yaml"  # the resolved recon config that eval / recon-bench ran with, in the run folder
VIDEO_HINT = "--video needs moviepy: pip install -e '.[video]' in a checkout (or pip install moviepy)"


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults shown on every option that has one (not on required options, nor "None"); description and epilog
    (the examples) kept line by line."""

    def _get_help_string(self, action: argparse.Action) -> str:
        if action.required or action.default is None or action.default is argparse.SUPPRESS:
            return action.help or ""
        return super()._get_help_string(action)


Subcommand = Callable[..., argparse.ArgumentParser]


def subcommand_factory(sub, verbosity: argparse.ArgumentParser) -> Subcommand:
    """`add(name, examples, func, **kw)`: a subcommand parser with its defaults in the help, copy-paste examples at
    its end, -v/-q, and itself as `args.subparser` (for one-line errors), dispatching to `func`."""

    def add(name: str, examples: list[str], func: Callable, **kw) -> argparse.ArgumentParser:
        epilog = "examples:\n" + "\n".join(f"  {line}" for line in examples)
        p = sub.add_parser(name, formatter_class=HelpFormatter, parents=[verbosity], epilog=epilog, **kw)
        p.set_defaults(subparser=p, func=func)
        return p

    return add


def check_env(args, env_id: str) -> None:
    import dreamgrasp_env

    if env_id not in dreamgrasp_env.ENV_IDS:
        args.subparser.error(f"--env: unknown env {env_id!r}; known: {', '.join(dreamgrasp_env.LATEST_ENV_IDS)}")


def check_objects(args, env_id: str, objects: int) -> None:
    """--objects within what the env's scenes hold, as one line (not gym.make's traceback mid-episode)."""
    from agents.evaluation.evaluate import object_range

    lo, hi = object_range(env_id)
    if not lo <= objects <= hi:
        args.subparser.error(f"--objects: {env_id} holds {lo} to {hi} objects per scene, got {objects}")


def check_agent(args, name: str) -> None:
    from agents.registry import check_agent_name

    try:
        check_agent_name(name)
    except ValueError as error:
        args.subparser.error(f"--agent: {error}")


def add_target_options(p: argparse.ArgumentParser) -> None:
    """--target-by and --clip-weights: how a built-in retrieval agent resolves the env's prompt (eval, rollout)."""
    from agents.perception.target import TARGET_BY

    p.add_argument(
        "--target-by",
        choices=TARGET_BY,
        default=None,
        help="retrieval, built-in agents: resolve the target prompt by the simulator's id (masks only), the "
        "prompt's pixel, its words, or its words through CLIP (--clip-weights); default: id with masks, else "
        "the pixel (words where the prompt has none)",
    )
    p.add_argument(
        "--clip-weights",
        type=Path,
        default=None,
        metavar="DIR",
        help="with --target-by clip: a local CLIP folder in the Hugging Face layout (openai/clip-vit-base-patch32's "
        "files; extra [clip]); nothing is downloaded",
    )


def target_choice(args, env_id: str, obs_mode: str) -> tuple[str | None, str | None]:
    """(target_by, the CLIP folder as an absolute path) of --target-by / --clip-weights; a one-line error when they
    do not fit the env, agent or obs mode."""
    from agents.evaluation.evaluate import check_target_by

    clip = str(args.clip_weights.resolve()) if args.clip_weights is not None else None
    try:
        check_target_by(env_id, args.agent, obs_mode, args.target_by, clip)
    except ValueError as error:
        args.subparser.error(str(error))
    return args.target_by, clip


def overrides(args) -> dict:
    """The `--set KEY=VALUE` items as nested config overrides; a bad key, type or range is one argparse line."""
    from recon.config import ConfigError, parse_overrides

    try:
        return parse_overrides(getattr(args, "set", None))
    except ConfigError as error:
        args.subparser.error(str(error))


def resolved_preset(args, preset: str, overrides: dict):
    """load_preset(preset, overrides), every config error one argparse line naming the option."""
    from recon import load_preset
    from recon.config import ConfigError

    try:
        return load_preset(preset, overrides or None)
    except ConfigError as error:
        args.subparser.error(f"--set: {error}" if overrides else f"--preset: {error}")
    except (FileNotFoundError, ValueError) as error:
        args.subparser.error(f"--preset: {error}")


def write_report(kind: str, out: Path) -> None:
    """index.html for a run folder; a report that fails is a warning, never a lost run."""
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
