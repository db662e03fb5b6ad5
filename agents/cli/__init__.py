"""The `dreamgrasp` command line.

`dreamgrasp demo` runs one seeded episode of each env with the DreamGrasp agent (built-in prior, CPU-fast
preset: no weights, no GPU) and saves the views (grasps drawn), third-person frames and a JSON log;
`rollout` runs one episode; `eval` runs many seeded episodes on a backend (serial, process, ray) and
writes CSV rows, a summary and a plot; `capture`, `reconstruct`, `recon-bench` and `recon-compare`
are the reconstruction side. Each subcommand is a parser function beside its `cmd_*` in this package's
modules (`episodes`, `evaluation`, `reconstruction`; `common` for what they share), dispatched by argparse.
"""

from __future__ import annotations

import argparse
import sys

from agents.cli.common import HelpFormatter, subcommand_factory
from agents.cli.episodes import add_demo, add_rollout
from agents.cli.evaluation import add_eval
from agents.cli.reconstruction import add_capture, add_recon_bench, add_recon_compare, add_reconstruct

SUBCOMMANDS = (add_demo, add_rollout, add_eval, add_reconstruct, add_capture, add_recon_bench, add_recon_compare)

# What an interrupted command says beside the signal, when the command itself did not say how far it got
# (eval and recon-bench count their rows): {out} is its --out.
STOP_NOTES = {
    "reconstruct": "nothing in {out} was replaced; run the same command to start again",
    "rollout": "the episode stopped; its pictures so far are in {out}",
    "demo": "the episode stopped; its pictures so far are in {out}",
    "capture": "the views in {out} may be incomplete; run the same command again",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dreamgrasp", description=__doc__.splitlines()[0], formatter_class=HelpFormatter
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    verbosity = argparse.ArgumentParser(add_help=False)
    verbosity.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    verbosity.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only, no progress bars")
    add = subcommand_factory(parser.add_subparsers(dest="command", required=True), verbosity)
    for add_subcommand in SUBCOMMANDS:
        add_subcommand(add)
    return parser


def _version() -> str:
    import importlib.metadata as md

    try:
        return md.version("dreamgrasp")
    except md.PackageNotFoundError:
        return "unknown (not installed)"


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
