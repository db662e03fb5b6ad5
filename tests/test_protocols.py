"""Named evaluation protocols (published scenes, checked before a run) and the summary's failure table and
planning-time quantiles."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from agents.cli import main
from agents.evaluation import PROTOCOLS, ROW_FIELDS, get_protocol, summarize
from agents.evaluation import protocols as protocols_module
from agents.evaluation.evaluate import summary_table
from agents.evaluation.protocols import (
    Protocol,
    ProtocolError,
    check_published,
    compare_scene,
    dumps,
    generate,
    load_published,
    published_folder,
)
from agents.evaluation.results import read_rows
from agents.evaluation.stats import failure_cause, failure_table, plan_s_quantiles

DECLUTTER, RETRIEVAL = "DreamGrasp/ShelfDeclutter-v1", "DreamGrasp/TargetRetrieval-v1"


# ---------------------------------------------------------------------------- the protocols
def test_protocols_are_fifty_test_scenes_with_dev_variants() -> None:
    base = {
        "declutter-2": (DECLUTTER, 2),
        "declutter-4": (DECLUTTER, 4),
        "declutter-6": (DECLUTTER, 6),
        "retrieval-4": (RETRIEVAL, 4),
        "retrieval-6": (RETRIEVAL, 6),
    }
    hard = {"declutter-4-hard": (DECLUTTER, 4), "retrieval-4-hard": (RETRIEVAL, 4)}
    assert set(PROTOCOLS) == {f"{n}{s}" for n in base | hard for s in ("", "-dev")}
    for name, (env, n) in (base | hard).items():
        split = "hard" if name in hard else "test"
        p, dev = get_protocol(name), get_protocol(f"{name}-dev")
        assert (p.env, p.objects, p.split, p.seeds) == (env, n, split, tuple(range(1000, 1050)))
        assert (dev.env, dev.objects, dev.split, dev.seeds) == (env, n, split, tuple(range(50)))
        assert not p.dev and dev.dev
    with pytest.raises(AttributeError):
        p.objects = 3  # frozen


def test_an_unknown_protocol_is_one_line_naming_the_known_ones() -> None:
    with pytest.raises(ValueError) as err:
        get_protocol("declutter-5")
    message = str(err.value)
    assert "\n" not in message and message.startswith("unknown protocol 'declutter-5'; known: ")
    assert all(name in message for name in PROTOCOLS)


@pytest.mark.parametrize("name", list(PROTOCOLS))
def test_every_protocol_has_a_published_file_for_its_settings(name) -> None:
    """The package ships a scene file per protocol, written for the protocol's env, count, split and seeds
    (benchmarks/make_protocols.py writes them)."""
    p = PROTOCOLS[name]
    record = load_published(p)
    assert [s["seed"] for s in record["scenes"]] == list(p.seeds)
    assert all(len(s["instances"]) == p.objects for s in record["scenes"])
    assert json.loads(dumps(record)) == record


def test_protocols_name_the_current_env_versions_and_older_runs_are_told_so(tmp_path) -> None:
    """The declutter protocols' scenes are ShelfDeclutter-v1's (protocol v2 changed them under -v0): the protocols and
    their files name v1; a scene file or a run folder written under -v0 is refused in one line that says why."""
    import dreamgrasp_env
    from agents.evaluation.evaluate import EvalSettings, run_eval
    from agents.evaluation.run_folder import RunFolderError

    assert {p.env for p in PROTOCOLS.values()} == set(dreamgrasp_env.LATEST_ENV_IDS) == {DECLUTTER, RETRIEVAL}
    assert all(load_published(p)["env"] == p.env for p in PROTOCOLS.values())
    p = get_protocol("declutter-2-dev")
    record = json.loads((published_folder() / "declutter-2-dev.json").read_text())
    (tmp_path / "declutter-2-dev.json").write_text(json.dumps(record | {"env": "DreamGrasp/ShelfDeclutter-v0"}))
    with pytest.raises(ProtocolError, match=r"other settings \(env\); regenerate it") as err:
        load_published(p, tmp_path)
    assert "\n" not in str(err.value)
    out = tmp_path / "run"
    out.mkdir()
    old = {"env": "DreamGrasp/ShelfDeclutter-v0", "agent": "oracle", "object_split": "test", "image_size": 64}
    (out / "config.json").write_text(json.dumps(old | {"protocol": "declutter-2-dev"}))
    with pytest.raises(RunFolderError) as err:
        run_eval(EvalSettings.for_protocol("declutter-2-dev", "oracle", out, limit=1, progress=False))
    message = str(err.value)
    assert (
        "\n" not in message
        and "DreamGrasp/ShelfDeclutter-v0 is out of date, DreamGrasp/ShelfDeclutter-v1 is its" in message
    )
    assert message.endswith("use --overwrite or another --out") and not (out / "episodes.csv").exists()


def test_a_missing_or_foreign_published_file_is_refused(tmp_path) -> None:
    p = get_protocol("declutter-2-dev")
    with pytest.raises(ProtocolError, match="no published scene file .*make_protocols.py --only declutter-2-dev"):
        load_published(p, tmp_path)
    record = json.loads((published_folder() / "declutter-2-dev.json").read_text())
    (tmp_path / "declutter-2-dev.json").write_text(json.dumps(record | {"objects": 4}))
    with pytest.raises(ProtocolError, match=r"other settings \(objects\)"):
        load_published(p, tmp_path)


def test_compare_scene_names_the_first_difference() -> None:
    p = get_protocol("retrieval-4")
    published = {"seed": 1000, "instances": {"1": "cup/09", "2": "mug/04"}, "target": 1}
    assert compare_scene(p, published, dict(published)) is None
    assert "object 2 to 'mug/09', published 'mug/04'" in compare_scene(
        p, published, published | {"instances": {"1": "cup/09", "2": "mug/09"}}
    )
    assert "target to 2" in compare_scene(p, published, published | {"target": 2})
    placed = published | {"xy_cm": {"1": [80.0, 3.0], "2": [70.0, -5.0]}}
    assert compare_scene(p, placed, placed | {"xy_cm": {"1": [80.3, 3.0], "2": [70.0, -5.2]}}) is None
    assert "object 2 at [70.0, -3.0] cm, published [70.0, -5.0] cm" in compare_scene(
        p, placed, placed | {"xy_cm": {"1": [80.0, 3.0], "2": [70.0, -3.0]}}
    )
    posed = published | {"poses": ["lying", "upright"]}
    assert compare_scene(p, posed, dict(posed)) is None
    assert "poses to ['upright', 'upright']" in compare_scene(p, posed, posed | {"poses": ["upright", "upright"]})


# ---------------------------------------------------------------------------- the failure table
def _row(
    seed: int,
    failure: str = "",
    reason: str = "",
    mean_plan_s: float = 0.5,
    decisions: int = 2,
    env: str = DECLUTTER,
    objects: int = 4,
) -> dict:
    return {
        "env": env,
        "agent": "oracle",
        "objects": objects,
        "seed": seed,
        "success": not failure,
        "steps": 2,
        "collisions": int(failure == "collision"),
        "reason": reason,
        "planning_s": mean_plan_s * decisions,
        "mean_plan_s": mean_plan_s,
        "execution_s": 1.0,
        "sim_s": 3.0,
        "decisions": decisions,
        "failure": failure,
    }


FAILED = [
    ("no plan", "no plan: no executable grasp for 3 (beer bottle)"),
    ("no plan", "no plan: no executable grasp for 1 (mug), 2 (cup)"),
    ("no plan", "no plan: no executable grasp for 4 (wine glass)"),
    ("collision", "collision: contact object 3 (bottle) - side_table during carry"),
    ("collision", "collision: contact object 1 (bottle) - side_table during carry"),
    ("collision", "collision: contact object 2 (mug) - side_table during carry"),  # another label: its own row
    ("collision", "collision: contact object 1 (bottle) - side_table during release"),  # another phase
    ("no plan", "no plan: no executable pick-and-place for any obstacle, and the target is blocked"),
    ("no plan", "no plan: no IK-feasible grasp trajectory for the target even in an empty shelf"),
    ("no plan", "no plan: perception lost the target (instance 3); perception lost 3 (flat: extents [0.1, 0.0] m)"),
    ("step limit", "step limit (unreachable)"),
    ("time limit", "time limit: the episode ran past its time limit"),
    ("error", "error: RTreeError: Coordinates must not have minimums more than maximums"),
]


def test_failure_causes_drop_ids_and_keep_labels_stages_and_phases() -> None:
    causes = [failure_cause(_row(i, k, r)) for i, (k, r) in enumerate(FAILED)]
    assert causes == [
        ("no plan", "no executable grasp", ""),
        ("no plan", "no executable grasp", ""),
        ("no plan", "no executable grasp", ""),
        ("collision", "bottle - side_table", "carry"),
        ("collision", "bottle - side_table", "carry"),
        ("collision", "mug - side_table", "carry"),
        ("collision", "bottle - side_table", "release"),
        ("no plan", "no executable pick-and-place for any obstacle", ""),
        ("no plan", "no IK-feasible grasp trajectory for the target", ""),
        ("no plan", "perception lost the target; perception lost: flat", ""),
        ("step limit", "last step: unreachable", ""),
        ("time limit", "", ""),
        ("error", "RTreeError", ""),
    ]
    # a finger that touched another object on the way in: the pair, and the phase the touch happened in
    late = _row(
        0,
        "collision",
        "collision: contact robot/panda_leftfinger (during approach) - object 2 (beer bottle) during close",
    )
    assert failure_cause(late) == ("collision", "robot/panda_leftfinger - beer bottle", "approach")
    # rows written before the `failure` column: the kind comes from the reason
    old = _row(0, "collision", "collision: contact object 5 (cup) - shelf/left_wall during lift") | {"failure": ""}
    assert failure_cause(old) == ("collision", "cup - shelf/left_wall", "lift")


# The same failures as rows with outcome columns (what `run_episode` writes today): the reason is words for
# people only, and the table reads the columns. The reasons here say nothing the table could parse.
def _new(seed: int, failure: str, **outcome) -> dict:
    cols = {"stage": "", "phase": "", "pairs": "[]", "lost": "[]", "error_type": "", "last_step": ""}
    cols |= {k: json.dumps(v) if isinstance(v, list) else v for k, v in outcome.items()}
    return _row(seed, failure, reason="(words for people)") | cols


NEW = [
    _new(0, "no plan", stage="no executable grasp"),
    _new(1, "no plan", stage="no executable grasp"),
    _new(2, "no plan", stage="no executable grasp"),
    _new(3, "collision", phase="carry", pairs=[["bottle", "side_table", "carry"]], last_step="collision"),
    _new(4, "collision", phase="carry", pairs=[["bottle", "side_table", "carry"]], last_step="collision"),
    _new(5, "collision", phase="carry", pairs=[["mug", "side_table", "carry"]], last_step="collision"),
    _new(6, "collision", phase="release", pairs=[["bottle", "side_table", "release"]], last_step="collision"),
    _new(7, "no plan", stage="no executable pick-and-place for any obstacle"),
    _new(8, "no plan", stage="no IK-feasible grasp trajectory for the target"),
    _new(9, "no plan", stage="perception lost the target", lost=["flat"]),
    _new(10, "step limit", last_step="unreachable"),
    _new(11, "time limit"),
    _new(12, "error", error_type="RTreeError"),
]


def test_failure_causes_come_from_the_outcome_columns_and_match_old_rows() -> None:
    old = [failure_cause(_row(i, k, r)) for i, (k, r) in enumerate(FAILED)]
    assert [failure_cause(r) for r in NEW] == old
    late = _new(0, "collision", phase="close", pairs=[["robot/panda_leftfinger", "beer bottle", "approach"]])
    assert failure_cause(late) == ("collision", "robot/panda_leftfinger - beer bottle", "approach")
    failed_step = _new(0, "no plan", stage="the last step failed", last_step="empty_grasp", lost=["empty mesh", "flat"])
    assert failure_cause(failed_step) == (
        "no plan",
        "the last step failed (empty_grasp); perception lost: empty mesh, flat",
        "",
    )
    old_failed_step = _row(0, "no plan", "no plan: the last step failed (empty_grasp) after 2 re-plans")
    assert failure_cause(old_failed_step)[1] == "the last step failed (empty_grasp)"
    assert failure_table(NEW) == failure_table([_row(i, k, r) for i, (k, r) in enumerate(FAILED)])


def test_old_rows_are_migrated_to_outcome_columns() -> None:
    from agents.evaluation.results import upgraded

    row = upgraded(
        _row(
            0, "collision", "collision: contact robot/panda_hand - shelf/board, object 2 (mug) - side_table during lift"
        )
        | {"decision_s": "3.400 0.200"}
    )
    assert json.loads(row["pairs"]) == [["mug", "side_table", "lift"], ["robot/panda_hand", "shelf/board", "lift"]]
    assert (row["phase"], row["last_step"], json.loads(row["decision_s"])) == ("lift", "collision", [3.4, 0.2])
    lost = upgraded(
        _row(
            0,
            "no plan",
            "no plan: perception returned no instances; perception lost 2 (flat: extents [0.1, 0.0] m), 4 (empty mesh)",
        )
    )
    assert (lost["stage"], json.loads(lost["lost"])) == ("perception returned no instances", ["empty mesh", "flat"])
    error = upgraded(_row(0, "error", "error: ValueError: bad (3, 4)"))
    assert error["error_type"] == "ValueError" and error["stage"] == "" and error["reason"].endswith("(3, 4)")
    assert upgraded(NEW[3]) is NEW[3]  # a row with today's columns is left as it is


def test_the_failure_table_groups_counts_and_sorts_largest_first() -> None:
    rows = [_row(i, k, r) for i, (k, r) in enumerate(FAILED)] + [_row(100 + i) for i in range(7)]
    table = failure_table(rows)
    assert [(t["failure"], t["detail"], t["phase"], t["episodes"]) for t in table[:2]] == [
        ("no plan", "no executable grasp", "", 3),
        ("collision", "bottle - side_table", "carry", 2),
    ]
    assert [t["episodes"] for t in table] == sorted((t["episodes"] for t in table), reverse=True)
    assert sum(t["episodes"] for t in table) == len(FAILED) and len(table) == 10
    assert table[0]["fraction"] == pytest.approx(3 / 20)  # a share of all episodes, successes included
    (s,) = summarize(rows)
    assert s["failure_table"] == table and s["failure_reasons"]["no plan"] == 6
    md = summary_table([s])
    assert "| no plan | no executable grasp | - | 3 | 0.15 |" in md
    assert "| collision | bottle - side_table | carry | 2 | 0.10 |" in md
    assert md.index("no executable grasp") < md.index("bottle - side_table") < md.index("| time limit |")


def test_summary_groups_by_env_and_object_count() -> None:
    rows = [
        _row(0),
        _row(1, "no plan", "no plan: no executable grasp for 1 (cup)"),
        _row(0, env=RETRIEVAL),
        _row(0, objects=2),
    ]
    summary = summarize(rows)
    assert [(s["env"], s["objects"], s["episodes"]) for s in summary] == [
        (DECLUTTER, 2, 1),
        (DECLUTTER, 4, 2),
        (RETRIEVAL, 4, 1),
    ]
    assert "Failures, ShelfDeclutter-v1 with 4 objects: 1 of 2 episodes." in summary_table(summary)


def test_planning_seconds_per_decision_median_and_p90() -> None:
    means = [0.1 * k for k in range(1, 11)]  # 0.1 .. 1.0
    rows = [_row(i, mean_plan_s=m) for i, m in enumerate(means)] + [_row(20, mean_plan_s=0.0, decisions=0)]
    median, p90 = plan_s_quantiles(rows)  # the episode that made no decision does not count
    assert median == pytest.approx(0.55) and p90 == pytest.approx(np.percentile(means, 90)) == pytest.approx(0.91)
    assert all(math.isnan(x) for x in plan_s_quantiles([_row(0, decisions=0)]))
    # Rows with each decision's time count every decision, not the episode's mean: one slow first
    # decision (the whole declutter plan) and three cheap ones give a median of the cheap ones.
    timed = [_row(i, mean_plan_s=1.0, decisions=4) | {"decision_s": "3.400 0.200 0.200 0.200"} for i in range(3)]
    assert plan_s_quantiles(timed) == pytest.approx((0.2, 3.4))  # old rows: space-joined seconds
    as_json = [t | {"decision_s": "[3.4, 0.2, 0.2, 0.2]"} for t in timed]  # today: a JSON list
    assert plan_s_quantiles(as_json) == pytest.approx((0.2, 3.4))
    (s,) = summarize(rows)
    assert (s["plan_s_per_decision_median"], s["plan_s_per_decision_p90"]) == pytest.approx((0.55, 0.91))
    (s,) = summarize([_row(0, "error", "error: X: y", decisions=0)])
    assert s["plan_s_per_decision_median"] is None and "| - | - |" in summary_table([s])


# ---------------------------------------------------------------------------- the CLI
@pytest.mark.parametrize(
    "args, message",
    [
        (["--protocol", "declutter-2", "--env", DECLUTTER], "--env: not allowed with --protocol"),
        (["--protocol", "declutter-2", "--objects", "2"], "--objects: not allowed with --protocol"),
        (["--protocol", "declutter-2", "--episodes", "3"], "--episodes: not allowed with --protocol"),
        (["--protocol", "declutter-2", "--seed0", "3"], "--seed0: not allowed with --protocol"),
        (["--protocol", "declutter-2", "--split", "test"], "--split: not allowed with --protocol"),
        (["--protocol", "declutter-5"], "--protocol: unknown protocol 'declutter-5'; known: declutter-2,"),
        (["--protocol", "declutter-2", "--limit", "51"], "--limit: 51 is not within 1..50"),
        (["--env", DECLUTTER, "--limit", "1"], "--limit: only with --protocol"),
        ([], "the following arguments are required: --env (or --protocol)"),
    ],
)
def test_bad_protocol_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, message) -> None:
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        main(["eval", *args, "--out", str(out)])
    err = capsys.readouterr().err
    assert stop.value.code == 2, err
    assert message in err and err.strip().splitlines()[-1].startswith("dreamgrasp eval: error:")
    assert not out.exists()


def test_a_tampered_published_scene_stops_the_run_with_one_line(tmp_path, monkeypatch, capsys) -> None:
    """The first scene is reset and compared before anything is written: a stale file (here, a wrong
    instance name) says the sampler changed and how to regenerate."""
    folder = tmp_path / "published"
    folder.mkdir()
    record = json.loads((published_folder() / "declutter-2-dev.json").read_text())
    record["scenes"][0]["instances"]["1"] = "teapot/01"
    (folder / "declutter-2-dev.json").write_text(dumps(record))
    monkeypatch.setattr(protocols_module, "published_folder", lambda: folder)
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as stop:
        main(["eval", "--protocol", "declutter-2-dev", "--limit", "1", "--out", str(out), "-q"])
    message = str(stop.value.code)
    assert message.startswith("dreamgrasp eval: protocol declutter-2-dev: the env's scene sampler changed (seed 0 ")
    assert "published 'teapot/01'" in message and "benchmarks/make_protocols.py --only declutter-2-dev" in message
    assert "\n" not in message and not out.exists()


def test_the_published_first_scenes_are_what_the_env_resets_to() -> None:
    """The shipped files are fresh: the env resets each published protocol's first scene to its instances. A
    change to the object library or a scene sampler fails here; regenerate with benchmarks/make_protocols.py."""
    for name in ("declutter-2-dev", "retrieval-4", "declutter-4-hard-dev", "retrieval-4-hard"):
        check_published(get_protocol(name))


def _fresh_first_scene(folder: Path, name: str) -> None:
    """A published file for `name` whose first scene is what this env resets to (the others are the shipped
    ones: only the first is checked), so that a run does not depend on the shipped files being fresh."""
    p = get_protocol(name)
    record = json.loads((published_folder() / f"{name}.json").read_text())
    record["scenes"][0] = generate(Protocol(name, p.env, p.objects, p.split, p.seeds[:1]))["scenes"][0]
    folder.mkdir(exist_ok=True)
    (folder / f"{name}.json").write_text(dumps(record))


def test_eval_runs_the_first_scene_of_a_protocol(tmp_path, monkeypatch, capsys) -> None:
    """--limit 1: one oracle episode of declutter-2-dev (seed 0), summarised as a part of the protocol."""
    _fresh_first_scene(tmp_path / "published", "declutter-2-dev")
    monkeypatch.setattr(protocols_module, "published_folder", lambda: tmp_path / "published")
    out = tmp_path / "run"
    assert (
        main(["eval", "--protocol", "declutter-2-dev", "--limit", "1", "--image-size", "64", "--out", str(out), "-q"])
        == 0
    )
    printed = capsys.readouterr().out
    rows = read_rows(out / "episodes.csv")
    assert [(r["env"], int(r["objects"]), int(r["seed"])) for r in rows] == [(DECLUTTER, 2, 0)]
    assert set(rows[0]) == set(ROW_FIELDS)
    config = json.loads((out / "config.json").read_text())
    assert config["protocol"] == "declutter-2-dev" and config["seeds"] == [0] and config["object_split"] == "test"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rows"][0]["episodes"] == 1 and "plan_s_per_decision" in summary["notes"]
    md = (out / "summary.md").read_text()
    assert md.startswith("# protocol declutter-2-dev (first 1 of its 50 scenes: not the full protocol)")
    assert "planning s / decision, median" in md and "planning s / decision, median" in printed
    # another protocol into the same folder is refused, naming the setting
    with pytest.raises(SystemExit, match="protocol 'declutter-2-dev' here, 'declutter-4-dev' now"):
        main(["eval", "--protocol", "declutter-4-dev", "--limit", "1", "--out", str(out), "-q"])


def test_the_generator_script_writes_and_checks_a_protocol(tmp_path, monkeypatch, capsys) -> None:
    """benchmarks/make_protocols.py --only NAME --out DIR writes the file `eval` checks against, and --check
    finds a tampered one stale (a protocol cut to 2 seeds here, to keep it to a few resets)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "make_protocols", Path(__file__).parents[1] / "benchmarks" / "make_protocols.py"
    )
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    small = Protocol("declutter-2-dev", DECLUTTER, 2, "test", (0, 1))
    monkeypatch.setitem(script.PROTOCOLS, "declutter-2-dev", small)
    assert script.main(["--only", "declutter-2-dev", "--out", str(tmp_path)]) == 0
    record = load_published(small, tmp_path)
    assert [s["seed"] for s in record["scenes"]] == [0, 1]
    assert all(len(s["instances"]) == 2 and all("/" in n for n in s["instances"].values()) for s in record["scenes"])
    record["scenes"][1]["instances"]["2"] = "teapot/01"
    (tmp_path / "declutter-2-dev.json").write_text(dumps(record))
    capsys.readouterr()
    assert script.main(["--only", "declutter-2-dev", "--out", str(tmp_path), "--check"]) == 1
    assert "declutter-2-dev: stale: seed 1 resets object 2 to" in capsys.readouterr().out
