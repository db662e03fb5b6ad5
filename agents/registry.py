"""Agents by command-line name: `oracle`, the paper's baselines and DreamGrasp, `recon:<preset>`, or a user's
factory `my_pkg.my_module:make_agent` (or `path/to/file.py:make_agent`). `AgentSpec.parse` reads a name (the one
place that does); `make_agent(name, env, seed, recon, target_by, clip_weights)` builds the agent, with a resolved
recon config and (retrieval) the way it resolves the env's target prompt when given.

The Zero123* and DreamGrasp agents use the built-in prior and the CPU-fast presets: no weights needed. A factory
is called as `factory(env, seed)` and returns an object with `reset(obs, info)` and `act(obs, info) -> action`
(`act(obs)` works too; `close()` is called when it has one; raise `agents.NoPlan` to end an episode as "no plan").
"""

from __future__ import annotations

import difflib
import importlib
import importlib.util
import inspect
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from agents.agent import Agent
from agents.perception import OraclePerception, Perception, ReconPerception

# Command-line agent -> recon preset ("recon:<preset>" names any preset shipped with recon, or a YAML path).
AGENT_PRESETS = {"cgc": "cgc", "zero123star": "zero123star_builtin_fast", "dreamgrasp": "dreamgrasp_agent_fast"}
AGENTS = ("oracle", *AGENT_PRESETS)
RECON_PREFIX = "recon:"


@dataclass(frozen=True)
class AgentSpec:
    """An agent's command-line name, parsed once (every caller goes through `AgentSpec.parse`).

    kind "oracle"; "recon" (a built-in agent's preset, or `recon:<preset>` with a preset name or YAML path in
    `preset`); or "factory" (`module:function` or `file.py:function` in `factory`, imported by `check` and
    `make_agent`, not by `parse`). `name` is the name as given: the rows' agent column."""

    name: str
    kind: Literal["oracle", "recon", "factory"]
    preset: str | None = None
    factory: str | None = None

    @classmethod
    def parse(cls, name: str) -> AgentSpec:
        """The spec of `name`; a one-line ValueError (with the known names, and the nearest) if it names none."""
        if name == "oracle":
            return cls(name, "oracle")
        if name in AGENT_PRESETS:
            return cls(name, "recon", preset=AGENT_PRESETS[name])
        if name.startswith(RECON_PREFIX):
            from recon import available_presets
            from recon.config import preset_hint

            preset = name[len(RECON_PREFIX) :]
            if preset in available_presets() or (preset.endswith((".yaml", ".yml")) and Path(preset).is_file()):
                return cls(name, "recon", preset=preset)
            raise ValueError(
                f"unknown recon preset {preset!r}{preset_hint(preset)}; available: {', '.join(available_presets())}, "
                "or a YAML path"
            )
        if ":" in name:
            return cls(name, "factory", factory=name)
        close = difflib.get_close_matches(name, AGENTS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"unknown agent {name!r}{hint}; known: {', '.join(AGENTS)}, {RECON_PREFIX}<preset>, "
            "or a factory my_pkg.my_module:make_agent"
        )

    def check(self) -> None:
        """A factory's module imports and names a callable (a one-line ValueError otherwise)."""
        if self.kind == "factory":
            load_factory(self.factory)

    def recon_config(self, overrides: dict | None = None):
        """The resolved `ReconConfig` of a recon agent (its preset with `overrides` merged); None for the others."""
        if self.kind != "recon":
            return None
        from recon import load_preset

        return load_preset(self.preset, overrides or None)


def check_agent_name(name: str) -> None:
    """Refuse an unknown agent name (with the list), or a factory that does not import, before any episode starts."""
    AgentSpec.parse(name).check()


def load_factory(spec: str) -> Callable[..., Any]:
    """The callable behind `module:attr` (the current folder importable, as `python -m` has it) or `file.py:attr`.

    Each problem is a one-line ValueError: no module or file, an import that fails, no such attribute (with a
    did-you-mean), an attribute that is not callable."""
    module_name, _, attr = spec.rpartition(":")
    if not module_name or not attr or not attr.isidentifier():
        raise ValueError(f"{spec!r} is not a factory: write MODULE:FUNCTION, e.g. my_pkg.my_module:make_agent")
    try:
        if module_name.endswith(".py"):
            path = Path(module_name)
            if not path.is_file():
                raise ValueError(f"{spec!r}: no file {module_name}")
            name = f"dreamgrasp_user_agent_{path.stem}"
            module = sys.modules.get(name)
            if module is None or getattr(module, "__file__", None) != str(path.resolve()):
                loader_spec = importlib.util.spec_from_file_location(name, path.resolve())
                module = importlib.util.module_from_spec(loader_spec)
                sys.modules[name] = module
                loader_spec.loader.exec_module(module)
        else:
            if os.getcwd() not in sys.path and "" not in sys.path:
                sys.path.insert(0, os.getcwd())  # a console script does not see the current folder otherwise
            module = importlib.import_module(module_name)
    except ModuleNotFoundError as error:
        top = module_name.split(".")[0]
        if error.name and (error.name == module_name or module_name.startswith(error.name + ".") or error.name == top):
            raise ValueError(
                f"{spec!r}: no module named {error.name!r} (run from the folder that holds it, or install it)"
            ) from None
        raise ValueError(f"{spec!r}: importing {module_name} failed: {error}") from None
    except ValueError:
        raise
    except Exception as error:  # noqa: BLE001 - the user's module: any error while importing it, in one line
        raise ValueError(f"{spec!r}: importing {module_name} failed: {type(error).__name__}: {error}") from None
    if not hasattr(module, attr):
        public = [n for n in dir(module) if not n.startswith("_") and callable(getattr(module, n))]
        close = difflib.get_close_matches(attr, public, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"{spec!r}: module {module_name} has no attribute {attr!r}{hint}")
    factory = getattr(module, attr)
    if not callable(factory):
        raise ValueError(
            f"{spec!r}: {attr} is a {type(factory).__name__}, not callable; name a function or class taking (env, seed)"
        )
    return factory


def resolves_target(name: str) -> bool:
    """Whether the agent called `name` finds the retrieval target from the env's prompt (`info["target"]`'s point
    or text) rather than from a simulator id, which `obs_mode="rgb"` does not give. The built-in agents do
    (`RetrievalConfig.target_by` follows the obs mode); a user's factory says so with `resolves_target = True`
    on the factory (a class attribute, or an attribute of the function)."""
    spec = AgentSpec.parse(name)
    if spec.kind != "factory":
        return True
    return bool(getattr(load_factory(name), "resolves_target", False))


@dataclass
class FactoryConfig:
    """What an episode log records of a user's agent."""

    factory: str


@dataclass
class _FactoryPerception:
    name: str


class FactoryAgent(Agent):
    """A user's agent (from `factory(env, seed)`) behind the interface the rollout and evaluation use."""

    name = "factory"

    def __init__(self, spec: str, inner: Any, seed: int) -> None:
        missing = [m for m in ("reset", "act") if not callable(getattr(inner, m, None))]
        if missing:
            raise ValueError(f"{spec}: the factory returned a {type(inner).__name__} without {' and '.join(missing)}()")
        super().__init__(_FactoryPerception(f"factory {spec}"), seed)
        self.inner, self.config = inner, FactoryConfig(spec)
        params = inspect.signature(inner.act).parameters.values()
        positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD, p.VAR_POSITIONAL)]
        self._act_takes_info = len(positional) >= 2 or any(p.kind == p.VAR_POSITIONAL for p in positional)

    @property
    def decisions(self) -> list:  # the user's agent may keep agents.Decision records
        return list(getattr(self.inner, "decisions", None) or [])

    @decisions.setter
    def decisions(self, value: list) -> None:
        pass

    def reset(self, obs: dict, info: dict) -> None:
        self.inner.reset(obs, info)

    def act(self, obs: dict, info: dict | None = None) -> dict:
        return self.inner.act(obs, info) if self._act_takes_info else self.inner.act(obs)

    def close(self) -> None:
        if callable(getattr(self.inner, "close", None)):
            self.inner.close()


def preset_of(name: str) -> str | None:
    """The recon preset behind a reconstruction-based agent name (None for the oracle and factories)."""
    return AgentSpec.parse(name).preset


def make_perception(name: str, env, recon=None) -> Perception:
    """The agent's perception: the oracle's, or a reconstruction with `recon` (a resolved `ReconConfig`, as an
    `EpisodeSpec` carries it) or else the agent's preset."""
    spec = AgentSpec.parse(name)
    if spec.kind == "oracle":
        return OraclePerception(env)
    if spec.kind != "recon":
        raise ValueError(f"agent {name!r} is a factory: it makes its own perception")
    return ReconPerception(recon if recon is not None else spec.preset)


def checks_target_vs_obstacles(name: str, recon=None) -> bool:
    """The paper's setting: the oracle and methods with the refinement stage check the carried target
    against the other objects; the baselines (no refinement, noisy instances) do not."""
    spec = AgentSpec.parse(name)
    if spec.kind == "oracle":
        return True
    return (recon if recon is not None else spec.recon_config()).refine.iterations > 0


def make_agent(
    name: str, env, seed: int, recon=None, target_by: str | None = None, clip_weights: str | None = None
) -> Agent:
    """An agent by command-line name (or a user's `module:factory`), for the env's task; a recon agent
    reconstructs with `recon` (a resolved `ReconConfig`) when given, else with its preset. A built-in retrieval
    agent resolves the env's prompt by `target_by` (`RetrievalConfig.target_by`, with `clip_weights` for "clip";
    None: by obs mode); a factory or a declutter env refuses one.

    Baselines without a refinement stage plan without target-vs-obstacle checks (the paper's setting:
    their noisy instances collide falsely); the oracle and DreamGrasp check them. The setting is in
    the agent's `config` and in every decision log.
    """
    spec = AgentSpec.parse(name)
    if spec.kind == "factory":
        if recon is not None:
            raise ValueError(f"agent {name!r} is a factory: it takes no recon config")
        if target_by is not None:
            raise ValueError(f"agent {name!r} is a factory: it resolves the target itself (no target_by)")
        return FactoryAgent(name, load_factory(spec.factory)(env, seed), seed)
    from agents.planners.common import PlannerConfig
    from agents.planners.declutter import DeclutterAgent
    from agents.planners.retrieval import RetrievalAgent, RetrievalConfig

    if spec.kind == "recon" and recon is None:
        recon = spec.recon_config()
    perception = make_perception(name, env, recon)
    planner = PlannerConfig(check_target_vs_obstacles=checks_target_vs_obstacles(name, recon))
    if env.unwrapped.task_name == "declutter":
        if target_by is not None or clip_weights is not None:
            raise ValueError("target_by and clip_weights are for a retrieval env: declutter has no target")
        return DeclutterAgent(perception, planner, seed=seed)
    config = RetrievalConfig(planner=planner, target_by=target_by, clip_weights=clip_weights)
    return RetrievalAgent(perception, config, seed=seed)
