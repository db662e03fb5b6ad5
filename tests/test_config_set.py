"""`--set KEY=VALUE` on reconstruct, recon-bench and eval, and the config loader's type and range checks (issue 18):
a wrong key, a wrong type and an out-of-range value are each one clear line (exit 2) before anything is written."""

from __future__ import annotations

from pathlib import Path

import pytest

from agents.cli import main
from recon.config import ConfigError, load_preset, parse_overrides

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
            "DreamGrasp/ShelfDeclutter-v0",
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
            "DreamGrasp/ShelfDeclutter-v0",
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


def test_set_into_a_folder_another_run_is_writing_stops_before_its_preset_is_rewritten(tmp_path: Path) -> None:
    """The workers of the run in the folder load its pinned preset by name: a second run's --set (even with
    --overwrite) must not rewrite that file before it finds the folder busy."""
    from agents.evaluation.run_folder import RunLock

    out = tmp_path / "run"
    out.mkdir()
    for argv in (
        ["eval", "--env", "DreamGrasp/ShelfDeclutter-v0", "--agent", "dreamgrasp", "--episodes", "1"],
        ["recon-bench", "--preset", "cgc_fast", "--scenes", "1"],
    ):
        with RunLock(out), pytest.raises(SystemExit, match="in use by another run"):
            main([*argv, "--set", "seed=7", "--overwrite", "--out", str(out)])
        assert not (out / "presets").exists(), argv
