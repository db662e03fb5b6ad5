"""`--set KEY=VALUE` on reconstruct, recon-bench and eval, and the config loader's type and range checks (issue 18):
a wrong key, a wrong type and an out-of-range value are each one clear line (exit 2) before anything is written."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch

from agents.cli import main
from agents.evaluation.results import read_rows
from recon.config import ConfigError, load_preset, parse_overrides

REPO = Path(__file__).resolve().parents[1]

BAD = {  # --set item -> what the one line must say
    "coarse.iteratons=200": "coarse has no key 'iteratons' (did you mean 'iterations'?)",
    "resolution=128px": "expected an int, got str '128px'",
    "coarse.iterations=-5": "-5 is out of range (must be >= 0)",
}


def _error_line(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as exit_:
        main(argv)
    assert exit_.value.code == 2
    lines = [line for line in capsys.readouterr().err.strip().splitlines() if line.strip()]
    return lines[-1]


@pytest.mark.parametrize("item", list(BAD))
def test_reconstruct_set_errors_are_one_line_and_write_nothing(item: str, tmp_path: Path, capsys) -> None:
    out = tmp_path / "recon"
    line = _error_line(capsys, ["reconstruct", "--input", str(tmp_path), "--set", item, "--out", str(out)])
    assert line == f"dreamgrasp reconstruct: error: --set {item}: {BAD[item]}", line
    assert not out.exists()


def test_eval_and_recon_bench_check_set_too(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    line = _error_line(
        capsys,
        [
            "eval",
            "--env",
            "DreamGrasp/ShelfDeclutter-v1",
            "--agent",
            "dreamgrasp",
            "--set",
            "prior.kind=shelf",
            "--out",
            str(out),
        ],
    )
    assert line.startswith("dreamgrasp eval: error: --set prior.kind=shelf: prior has no key 'kind'"), line
    assert "guidance" in line  # where the prior is chosen
    line = _error_line(
        capsys,
        [
            "eval",
            "--env",
            "DreamGrasp/ShelfDeclutter-v1",
            "--agent",
            "oracle",
            "--set",
            "coarse.iterations=3",
            "--out",
            str(out),
        ],
    )
    assert "has no recon config" in line
    line = _error_line(capsys, ["recon-bench", "--preset", "cgc_fast", "--set", "guidance=buildin", "--out", str(out)])
    assert line.endswith(
        "--set guidance=buildin: 'buildin' is not one of none, builtin, zero123 (did you mean 'builtin'?)"
    ), line
    assert not out.exists()


def test_the_loader_checks_presets_as_it_checks_set(tmp_path: Path) -> None:
    cases = {
        "resolution: '128px'": "recon.resolution: expected an int, got str '128px'",
        "coarse: {iterations: -5}": "recon.coarse.iterations: -5 is out of range",
        "prior: {fov_deg: 200}": "recon.prior.fov_deg: 200.0 is out of range (must be > 0 and <= 180)",
        "model: {init: hull}": "recon.model.init: 'hull' is not one of visual_hull, random, belief",
        "coarse: {include_background: 1}": "recon.coarse.include_background: expected true or false",
        "coarse: 3": "recon.coarse is a section (CoarseConfig), got int 3",
    }
    for text, message in cases.items():
        path = tmp_path / "p.yaml"
        path.write_text(f"base: cgc_fast\n{text}\n")
        with pytest.raises(ConfigError) as error:
            load_preset(path)
        assert message in str(error.value) and "\n" not in str(error.value)
    assert isinstance(ConfigError("x"), KeyError | TypeError | ValueError)  # what callers caught before


def test_set_values_are_yaml_scalars_merged_over_the_preset() -> None:
    overrides = parse_overrides(
        [
            "coarse.iterations=200",
            "guidance=builtin",
            "prior.elevation_range_deg=[0, 45]",
            "prior.floor_z=null",
            "optim.lr_means=1e-3",
        ]
    )
    config = load_preset("cgc_fast", overrides)
    assert (config.coarse.iterations, config.guidance, config.prior.elevation_range_deg) == (200, "builtin", [0, 45])
    assert config.prior.floor_z is None and config.optim.lr_means == 0.001
    assert config.coarse.render_ramp_end == load_preset("cgc_fast").coarse.render_ramp_end  # the rest unchanged
    with pytest.raises(
        ConfigError,
        match="coarse.dbscan_eps=0.1: coarse has no key 'dbscan_eps' \\(did you mean 'refine.dbscan_eps'\\?\\)",
    ):
        parse_overrides(["coarse.dbscan_eps=0.1"])
    with pytest.raises(ConfigError, match="expected KEY=VALUE"):
        parse_overrides(["coarse.iterations"])


def test_set_into_a_folder_another_run_is_writing_stops_before_anything_is_written(tmp_path: Path) -> None:
    """A second run's --set (even with --overwrite) into a folder another run is writing stops at the lock: no
    config.json, no preset file, nothing on $DREAMGRASP_PRESET_PATH (the resolved config travels in the specs)."""
    from agents.evaluation.run_folder import RunLock

    out = tmp_path / "run"
    out.mkdir()
    for argv in (
        ["eval", "--env", "DreamGrasp/ShelfDeclutter-v1", "--agent", "dreamgrasp", "--episodes", "1"],
        ["recon-bench", "--preset", "cgc_fast", "--scenes", "1"],
    ):
        with RunLock(out), pytest.raises(SystemExit, match="in use by another run"):
            main([*argv, "--set", "seed=7", "--overwrite", "--out", str(out)])
        assert not (out / "presets").exists() and not (out / "config.json").exists(), argv
        assert "DREAMGRASP_PRESET_PATH" not in os.environ


def test_the_dataclass_fields_are_the_one_source_of_choices_and_ranges() -> None:
    """Choices are the fields' Literal types and ranges their `bounded` metadata: the checks read them there
    (no table beside the dataclasses), so a field's own declaration decides what a value may be."""
    import dataclasses
    import typing

    import recon.config as config

    assert not any(hasattr(config, name) for name in ("CHOICES", "RANGES", "PAIRS", "HINTS"))
    hints = typing.get_type_hints(config.ModelConfig)
    assert typing.get_args(hints["init"]) == ("visual_hull", "random", "belief")
    fov = next(f for f in dataclasses.fields(config.PriorConfig) if f.name == "fov_deg")
    assert fov.metadata["range"] == (0, 180, True)
    with pytest.raises(ConfigError, match="x: 0.0 is out of range \\(must be > 0 and <= 180\\)"):
        config.check_value(float, 0.0, "x", fov.metadata)
    assert config.check_value(float, 0.0, "x") == 0.0  # no metadata: finite and >= 0
    with pytest.raises(ConfigError, match="'blak' is not one of random, black, white \\(did you mean 'black'\\?\\)"):
        parse_overrides(["refine.background=blak"])
    with pytest.raises(ConfigError, match="expected \\[low, high\\] with low <= high"):
        parse_overrides(["diffusion.elevation_range_deg=[50, 10]"])
    with pytest.raises(ConfigError, match="refine has no key 'steps' \\(did you mean 'refine.iterations'\\?\\)"):
        parse_overrides(["refine.steps=3"])
    for name in config.available_presets():  # every preset's values fit the fields they set
        loaded = load_preset(name)
        assert config.from_dict(config.ReconConfig, loaded.to_dict(), "recon") == loaded


def test_a_preset_or_agent_typo_suggests_the_nearest_name(tmp_path: Path, capsys) -> None:
    line = _error_line(
        capsys, ["reconstruct", "--input", str(tmp_path), "--preset", "cgc_fats", "--out", str(tmp_path / "r")]
    )
    assert line.startswith(
        "dreamgrasp reconstruct: error: --preset: no recon preset 'cgc_fats' (did you mean "
        "'cgc_fast'?); available: cgc, cgc_fast, "
    ), line
    env = ["eval", "--env", "DreamGrasp/ShelfDeclutter-v1", "--out", str(tmp_path / "e")]
    line = _error_line(capsys, [*env, "--agent", "recon:dreamgrasp_fats"])
    assert line.startswith(
        "dreamgrasp eval: error: --agent: unknown recon preset 'dreamgrasp_fats' (did you mean 'dreamgrasp_fast'?); "
    ), line
    line = _error_line(capsys, [*env, "--agent", "dreamgrap"])
    assert line.startswith("dreamgrasp eval: error: --agent: unknown agent 'dreamgrap' (did you mean 'dreamgrasp'?)")
    assert not (tmp_path / "e").exists() and not (tmp_path / "r").exists()


def test_agent_names_are_parsed_in_one_place() -> None:
    from agents.registry import AgentSpec, preset_of

    assert AgentSpec.parse("oracle") == AgentSpec("oracle", "oracle")
    assert AgentSpec.parse("dreamgrasp") == AgentSpec("dreamgrasp", "recon", preset="dreamgrasp_agent_fast")
    assert AgentSpec.parse("recon:cgc_fast").preset == "cgc_fast" and preset_of("zero123star") == (
        "zero123star_builtin_fast"
    )
    spec = AgentSpec.parse("examples/custom_agent.py:make_agent")  # parsing imports nothing
    assert (spec.kind, spec.factory, spec.recon_config()) == ("factory", "examples/custom_agent.py:make_agent", None)
    assert AgentSpec.parse("recon:cgc_fast").recon_config({"coarse": {"iterations": 7}}).coarse.iterations == 7
    with pytest.raises(ValueError, match="unknown agent 'psychic'; known: oracle, cgc, zero123star, dreamgrasp"):
        AgentSpec.parse("psychic")


def test_a_specs_recon_config_survives_pickling_and_builds_the_agent() -> None:
    """What the process and Ray backends send: the spec with its resolved config, the agent built from that."""
    import pickle
    from types import SimpleNamespace

    from agents.evaluation.episode import EpisodeSpec
    from agents.registry import make_agent

    recon = load_preset("dreamgrasp_agent_fast", parse_overrides(["coarse.iterations=7", "refine.iterations=0"]))
    spec = pickle.loads(pickle.dumps(EpisodeSpec("DreamGrasp/ShelfDeclutter-v1", "dreamgrasp", 2, 0, recon=recon)))
    assert spec.recon == recon and spec.agent == "dreamgrasp"
    env = SimpleNamespace(unwrapped=SimpleNamespace(task_name="declutter"))
    agent = make_agent(spec.agent, env, 0, spec.recon)
    assert agent.perception.config.coarse.iterations == 7 and agent.perception.name == "recon:dreamgrasp_agent_fast"
    assert not agent.config.check_target_vs_obstacles  # refine.iterations=0 from the config, not the preset's
    assert make_agent("dreamgrasp", env, 0).config.check_target_vs_obstacles  # the preset refines


@pytest.mark.skipif(torch.cuda.is_available(), reason="device=cuda must fail in the worker to be seen")
def test_eval_set_reaches_a_process_backend_worker_through_the_spec(tmp_path: Path, monkeypatch) -> None:
    """--set device=cuda on a machine without CUDA: tiny_cpu itself runs on the CPU, so the episode's error
    can only come from the override, which the spawned worker got in its EpisodeSpec (no environment variable,
    no preset file). The agent column keeps the name; config.json records the resolved config and the overrides."""
    monkeypatch.delenv("DREAMGRASP_PRESET_PATH", raising=False)
    out = tmp_path / "run"
    agent = f"recon:{REPO / 'examples' / 'tiny_cpu.yaml'}"
    argv = ["eval", "-q", "--env", "DreamGrasp/ShelfDeclutter-v1", "--agent", agent, "--objects", "1"]
    argv += ["--episodes", "1", "--image-size", "32", "--backend", "process", "--workers", "1", "--out", str(out)]
    assert main([*argv, "--set", "device=cuda"]) == 0
    (row,) = read_rows(out / "episodes.csv")
    assert row["agent"] == agent and row["failure"] == "error", row
    assert "device 'cuda' requested but CUDA is not available" in row["reason"], row["reason"]
    config = json.loads((out / "config.json").read_text())
    assert config["agent"] == agent and config["recon_overrides"] == {"device": "cuda"}
    assert config["recon"]["device"] == "cuda" and config["recon"]["coarse"]["iterations"] == 60  # tiny_cpu's
    assert not (out / "presets").exists() and "DREAMGRASP_PRESET_PATH" not in os.environ
    assert f"agent {agent} (--set device=cuda)" in (out / "summary.md").read_text()  # the title says it, as data
    with pytest.raises(SystemExit, match="recon.device 'cuda' here, 'cpu' now\\); use --overwrite"):
        main([*argv, "--set", "device=cpu"])  # another --set is another run: the folder's identity says so


def test_a_changed_recon_config_is_another_run(tmp_path: Path) -> None:
    from agents.evaluation.evaluate import EvalSettings, run_eval
    from agents.evaluation.run_folder import RunFolderError

    settings = EvalSettings("DreamGrasp/ShelfDeclutter-v1", "dreamgrasp", tmp_path, objects=[2], episodes=1)
    recon = load_preset("dreamgrasp_agent_fast").to_dict()
    recon["coarse"]["iterations"] = 3
    old = {"env": settings.env, "agent": "dreamgrasp", "object_split": "test", "image_size": 256, "protocol": None}
    (tmp_path / "config.json").write_text(json.dumps(old | {"recon": recon}))
    now = load_preset("dreamgrasp_agent_fast").coarse.iterations
    with pytest.raises(RunFolderError, match=f"recon.coarse.iterations 3 here, {now} now"):
        run_eval(settings)
    assert not (tmp_path / "episodes.csv").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="device=cuda must fail in the worker to be seen")
@pytest.mark.parametrize("backend", ["serial"])  # Ray pickles the same spec: test_agents runs its backend once
def test_the_serial_and_ray_backends_get_the_config_through_the_spec(backend: str) -> None:
    """As the process backend (above): the worker's agent reconstructs with the spec's config, not the preset's."""
    if backend == "ray":
        pytest.importorskip("ray")
    from agents.evaluation.backends import run_specs
    from agents.evaluation.episode import EpisodeSpec

    preset = str(REPO / "examples" / "tiny_cpu.yaml")
    recon = load_preset(preset, {"device": "cuda"})
    spec = EpisodeSpec("DreamGrasp/ShelfDeclutter-v1", f"recon:{preset}", 1, 0, recon=recon)
    rows: list[dict] = []
    try:
        run_specs([spec], backend, 1, 32, rows.append)
    finally:
        if backend == "ray":
            import ray

            ray.shutdown()
    (row,) = rows
    assert row["agent"] == f"recon:{preset}" and "device 'cuda' requested" in row["reason"], row["reason"]
