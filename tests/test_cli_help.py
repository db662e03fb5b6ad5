"""Every `dreamgrasp <subcommand> --help` ends with examples, and each example is a valid command line."""

from __future__ import annotations

import argparse
import shlex

import pytest

import dreamgrasp_env
from agents.cli import build_parser
from agents.evaluation.protocols import get_protocol
from agents.registry import check_agent_name
from recon import load_preset


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


SUBCOMMANDS = sorted(_subparsers())


def _examples(help_text: str) -> list[str]:
    tail = help_text.split("\nexamples:\n", 1)[1]
    return [line.strip() for line in tail.splitlines() if line.strip()]


@pytest.mark.parametrize("name", SUBCOMMANDS)
def test_help_ends_with_examples_that_parse(name: str) -> None:
    text = _subparsers()[name].format_help()
    assert "\nexamples:\n" in text, text
    examples = _examples(text)
    assert 1 <= len(examples) <= 3
    for line in examples:
        words = shlex.split(line)
        assert words[0] == "dreamgrasp", line
        args = build_parser().parse_args(words[1:])  # argparse exits (SystemExit) on a bad line
        # What the commands check later is right too: env ids, agents, protocols, presets exist.
        if getattr(args, "env", None) is not None:
            assert args.env in dreamgrasp_env.ENV_IDS, line
        if getattr(args, "agent", None) is not None:
            check_agent_name(args.agent)
        if getattr(args, "protocol", None) is not None:
            get_protocol(args.protocol)
        if getattr(args, "preset", None) not in (None, "oracle", "oracle_shifted"):
            load_preset(args.preset)


def test_every_subcommand_is_covered_and_defaults_still_show() -> None:
    assert {"demo", "rollout", "eval", "reconstruct", "capture", "recon-bench", "recon-compare"} <= set(SUBCOMMANDS)
    text = _subparsers()["capture"].format_help()
    assert "(default: 256)" in text  # --image-size: the defaults display is kept
