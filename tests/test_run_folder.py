"""The run folder both `eval` and `recon-bench` write: the lock, the identity check, resume, row repair and
atomic writes, on a small row format of its own (no env, no episode)."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from agents.evaluation.run_folder import (
    RowFormat,
    RunFolder,
    RunFolderBusy,
    RunFolderError,
    RunLock,
    atomic_write,
    atomic_write_json,
    versions,
)


def _valid(row: dict) -> bool:
    try:
        return None not in row and None not in row.values() and int(row["seed"]) >= 0 and float(row["value"]) >= 0
    except (KeyError, TypeError, ValueError):
        return False


ROWS = RowFormat(
    name="rows.csv", fields=["seed", "value", "note"], key=lambda r: (int(r["seed"]),), valid=_valid, what="scene"
)


def _folder(path: Path, **identity) -> RunFolder:
    return RunFolder(path, {"env": "a", "size": 64} | identity, ROWS)


def test_the_lock_refuses_a_second_writer_with_the_owner_and_is_released(tmp_path) -> None:
    with _folder(tmp_path):
        code = (
            "from pathlib import Path; from agents.evaluation.run_folder import RunLock\n"
            f"with RunLock(Path({str(tmp_path)!r})): pass\n"
        )
        other = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
        assert other.returncode != 0 and "RunFolderBusy" in other.stderr
        assert f"in use by another run (PID {os.getpid()})" in other.stderr
        with pytest.raises(RunFolderBusy, match="wait for it or use another --out"), _folder(tmp_path):
            pass
    with _folder(tmp_path), RunLock(tmp_path / "elsewhere"):  # released, and another folder has its own lock
        pass


def test_another_runs_folder_is_refused_naming_the_keys_before_anything_is_written(tmp_path) -> None:
    with _folder(tmp_path) as run:
        run.write_config({"env": "a", "size": 64, "episodes": 3})
        run.append([{"seed": 0, "value": 1.0}])
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    with pytest.raises(RunFolderError) as refused, _folder(tmp_path, env="b", size=32):
        pass
    message = str(refused.value)
    assert "env 'a' here, 'b' now" in message and "size 64 here, 32 now" in message
    assert "use --overwrite or another --out" in message
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()} == before  # nothing touched
    with pytest.raises(RunFolderError, match=r"\(size 64 here, 32 now\)"):  # only the key that differs is named
        _folder(tmp_path, size=32).check()
    with RunFolder(tmp_path, {"env": "b", "size": 32}, ROWS, overwrite=True) as run:  # --overwrite: the rows go
        assert run.resume() == [] and not run.rows_path.exists()
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(RunFolderError, match="is not JSON; use --overwrite or another --out"):
        _folder(tmp_path).check()


def test_a_key_an_older_folder_lacks_reads_as_its_default(tmp_path) -> None:
    (tmp_path / "config.json").write_text(json.dumps({"env": "a", "size": 64}))
    RunFolder(tmp_path, {"env": "a", "size": 64, "mode": "rgb+masks"}, ROWS, defaults={"mode": "rgb+masks"}).check()
    with pytest.raises(RunFolderError, match="mode 'rgb\\+masks' here, 'rgb' now"):
        RunFolder(tmp_path, {"env": "a", "size": 64, "mode": "rgb"}, ROWS, defaults={"mode": "rgb+masks"}).check()


def test_resume_skips_the_rows_done_and_appends_the_rest(tmp_path) -> None:
    with _folder(tmp_path) as run:
        run.write_config({"env": "a", "size": 64})
        assert run.resume() == [] and run.todo([(0,), (1,)]) == [(0,), (1,)]
        run.append([{"seed": 0, "value": 0.5, "note": 'a "quoted", note'}])
    with _folder(tmp_path) as run:
        assert [r["seed"] for r in run.resume()] == ["0"]
        assert run.todo([(0,), (1,), (2,)]) == [(1,), (2,)]
        run.append([{"seed": 1, "value": 0.25}, {"seed": 2, "value": 0.125}])
        assert run.todo([(0,), (1,), (2,)]) == []
        assert run.progress([(0,), (1,), (2,), (3,)]) == "3 of 4 scenes done; run the same command to resume"
    text = (tmp_path / "rows.csv").read_text()
    assert text.splitlines()[0] == "seed,value,note" and text.count("\n") == 4  # one header
    assert [r["note"] for r in ROWS.read(tmp_path / "rows.csv")] == ['a "quoted", note', "", ""]
    config = json.loads((tmp_path / "config.json").read_text())
    assert config["env"] == "a" and config["versions"]["commit"] and config["versions"]["python"]


@pytest.mark.parametrize("cut", [1, 3, 5])  # inside the last cell, inside the number, after the seed's comma
def test_a_torn_last_line_and_an_invalid_middle_row_are_dropped_with_a_warning(tmp_path, caplog, cut) -> None:
    path = tmp_path / "rows.csv"
    ROWS.append(path, [{"seed": s, "value": 1.5, "note": "x"} for s in range(3)])
    lines = path.read_text().splitlines(keepends=True)
    lines[2] = "1,not a number,x\r\n"  # an invalid row in the middle
    lines[-1] = lines[-1].rstrip("\r\n")[:-cut]  # a killed run's half-written last line (no newline)
    path.write_text("".join(lines))
    with caplog.at_level(logging.WARNING, logger="agents.evaluation.run_folder"):
        rows = _folder(tmp_path).resume()
    assert [r["seed"] for r in rows] == ["0"]
    assert "torn last line" in caplog.text and "1 invalid row" in caplog.text
    assert path.read_bytes() == b"seed,value,note\r\n0,1.5,x\r\n"  # rewritten whole: the next append starts clean
    ROWS.append(path, [{"seed": 1, "value": 2.0}])
    assert [r["seed"] for r in ROWS.read(path)] == ["0", "1"]


def test_a_rows_file_of_other_columns_is_refused_and_a_torn_first_write_is_not(tmp_path) -> None:
    strict = RowFormat("rows.csv", ROWS.fields, ROWS.key, _valid, old_headers=(("seed", "value"),), what="scene")
    path = tmp_path / "rows.csv"
    path.write_text("seed,valu")  # killed inside the first append: the header itself is torn
    with RunFolder(tmp_path, {"env": "a"}, strict) as run:
        assert run.resume() == [] and path.read_text() == "seed,value,note\n"
    path.write_text("seed,value\n0,1.0\n")  # an older header this format migrates
    with RunFolder(tmp_path, {"env": "a"}, strict) as run:
        assert [r["seed"] for r in run.resume()] == ["0"]
    path.write_text("seed,other\n0,1.0\n")
    with pytest.raises(RunFolderError, match="has other columns"):
        RunFolder(tmp_path, {"env": "a"}, strict).check()


def test_a_whole_file_is_not_rewritten(tmp_path) -> None:
    path = tmp_path / "rows.csv"
    ROWS.append(path, [{"seed": 0, "value": 1.0}])
    stamp = path.stat().st_mtime_ns
    assert len(ROWS.repair(path)) == 1 and path.stat().st_mtime_ns == stamp


class _Unserialisable:
    pass


def test_an_atomic_write_that_fails_midway_leaves_the_old_file(tmp_path) -> None:
    path = tmp_path / "summary.json"
    atomic_write_json(path, {"old": True})
    with pytest.raises(TypeError):  # json.dump has written part of the object when it reaches this one
        atomic_write_json(path, {"a": list(range(1000)), "b": _Unserialisable()})
    assert json.loads(path.read_text()) == {"old": True}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]  # no temporary file left behind

    atomic_write(path, "text ✓")
    assert path.read_text(encoding="utf-8") == "text ✓"
    atomic_write(path, b"\x89PNG")
    assert path.read_bytes() == b"\x89PNG"


def test_versions_name_the_commit_and_the_packages() -> None:
    v = versions(("numpy", "surely-not-installed-package"))
    assert v["numpy"] != "missing" and v["surely-not-installed-package"] == "missing"
    assert v["commit"] and v["python"].count(".") == 2
