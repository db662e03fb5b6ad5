"""Episode rows on disk: which rows are whole (`EPISODES`, the eval run folder's `RowFormat`), read back to resume.

Appending, the torn-line repair and the lock are the run folder's (`run_folder.RunFolder`); this module says what
an episode row is.

Rows written before the outcome columns existed (stage, phase, pairs, lost, error_type, last_step; `decision_s`
as space-joined seconds) are migrated on read (`upgraded`): this module is the one place where an old row's
`reason` text is read back into fields. New rows are written from the fields.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from agents.evaluation.rows import JSON_FIELDS, LATER_FIELDS, OUTCOME_FIELDS, ROW_FIELDS, Failure, clean_outcome
from agents.evaluation.run_folder import RowFormat

INT_FIELDS = ("objects", "seed", "steps", "collisions", "decisions")
FLOAT_FIELDS = ("planning_s", "mean_plan_s", "execution_s", "sim_s")
TRUE_STRINGS = ("True", "true", "1")
OPTIONAL_FIELDS = ("failure", *OUTCOME_FIELDS)  # absent from rows written before them: migrated
LATER_OPTIONAL = (*OPTIONAL_FIELDS, *LATER_FIELDS)  # a complete row may lack these


def is_success(row: dict) -> bool:
    return str(row["success"]) in TRUE_STRINGS


def json_list(cell: object) -> list:
    """A JSON-list cell as a list ('' and None read as empty)."""
    if isinstance(cell, list | tuple):
        return list(cell)
    return json.loads(cell) if cell else []


def decision_seconds(row: dict) -> list[float]:
    """Each decision's planning seconds: the `decision_s` JSON list, or (older rows) space-joined seconds."""
    cell = row.get("decision_s")
    if isinstance(cell, list | tuple):
        return [float(x) for x in cell]
    text = str(cell or "").strip()
    return [float(x) for x in (json.loads(text) if text.startswith("[") else text.split())]


# ---------------------------------------------------------------------------- migrating old rows
# The text of old rows: "no plan: <stage><detail>[; perception lost 3 (flat: ...), ...]",
# "collision: contact <a> - <b>[, ...] during <phase>", "step limit (<last step's reason>)",
# "error: <Type>: <message>". The stages are `agents.agent.NoPlanStage`'s values.
_OLD_STAGES = (
    "no executable grasp",
    "no executable pick-and-place for any obstacle",
    "no IK-feasible grasp trajectory for the target",
    "perception lost the target",
    "the target is no longer perceived",
    "perception returned no instances",
    "the planned sequence is done",
)
_LOST_NOTE = "; perception lost "
_STEP_FAILED = re.compile(r"^the last step failed \((?P<reason>[^()]*)\) after \d+ re-plans$")
_OBJECT = re.compile(r"^(?:object|obstacle) \d+ \((.*)\)$")  # an env body name: "object 3 (beer bottle)"
_INSTANCES = re.compile(r"\d+ \([^()]*(?:\([^()]*\)[^()]*)*\)(?:, \d+ \([^()]*(?:\([^()]*\)[^()]*)*\))*")
_COLLISION = re.compile(r"^collision: contact (?P<pairs>.*) during (?P<phase>[^()]*)$")
_EARLY = re.compile(r"^(.*) \(during ([^()]*)\)$")  # a robot link that touched an object before the grasp
_STEP_LIMIT = re.compile(r"^step limit \((.*)\)$")
_ERROR = re.compile(r"^error: (?P<type>[A-Za-z_][\w.]*): ")
_LOST_ENTRY = re.compile(r"^\d+ \((.*)\)$")


def _split_top(text: str, sep: str) -> list[str]:
    """`text` split at `sep` outside parentheses and brackets."""
    parts, depth, start, i = [], 0, 0, 0
    while i < len(text):
        if text[i] in "([":
            depth += 1
        elif text[i] in ")]":
            depth -= 1
        if depth == 0 and text.startswith(sep, i):
            parts.append(text[start:i])
            i = start = i + len(sep)
            continue
        i += 1
    return parts + [text[start:]]


def _generic(text: str) -> str:
    """Free text with instance lists and numbers replaced, so that old rows differing only in them group."""
    return re.sub(r"\d+(?:\.\d+)?", "N", _INSTANCES.sub("…", text)).strip()


def _lost_kinds(note: str) -> list[str]:
    """The kinds of loss in a perception note "2 (flat: extents [...] m), 4 (empty mesh)": ["empty mesh", "flat"]."""
    kinds = set()
    for entry in _split_top(note, ", "):
        m = _LOST_ENTRY.match(entry.strip())
        kinds.add(_generic((m.group(1) if m else entry).split(":")[0]))
    return sorted(kinds)


def _body(name: str) -> tuple[str, str | None]:
    """An old pair's body without its instance id (an object keeps its label), and the phase written beside a
    robot link that touched an object before the grasp ("robot/panda_leftfinger (during approach)")."""
    name = name.strip()
    m = _EARLY.match(name)
    if m:
        return _body(m.group(1))[0], m.group(2)
    m = _OBJECT.match(name)
    return (m.group(1) if m else name), None


def outcome_from_text(failure: str, reason: str) -> dict:
    """The outcome columns of an old row, read from its failure kind and `reason` text."""
    out = clean_outcome()
    reason = (reason or "").strip()
    if failure == Failure.NO_PLAN:
        main, _, lost = reason.removeprefix("no plan:").strip().partition(_LOST_NOTE)
        step = _STEP_FAILED.match(main)
        if step:
            out.update(stage="the last step failed", last_step=step.group("reason"))
        else:
            out["stage"] = next((s for s in _OLD_STAGES if main.startswith(s)), None) or _generic(main)
        out["lost"] = json.dumps(_lost_kinds(lost) if lost else [])
    elif failure == Failure.COLLISION:
        out["last_step"] = "collision"
        m = _COLLISION.match(reason)
        if m:
            pairs = set()
            for pair in _split_top(m.group("pairs"), ", "):
                bodies = [_body(side) for side in _split_top(pair, " - ")]
                phase = next((ph for _, ph in bodies if ph), m.group("phase"))
                pairs.add((*(b for b, _ in bodies), phase))
            out.update(phase=m.group("phase"), pairs=json.dumps([list(p) for p in sorted(pairs)]))
    elif failure == Failure.STEP_LIMIT:
        m = _STEP_LIMIT.match(reason)
        out["last_step"] = "" if not m or m.group(1) == "ok" else _generic(m.group(1))
    elif failure == Failure.ERROR:
        m = _ERROR.match(reason)
        out["error_type"] = m.group("type") if m else ""
    return out


def old_failure_kind(row: dict) -> str:
    """The failure kind of a failed row written before the `failure` column: the word before its reason's colon."""
    reason = row.get("reason") or ""
    for f in Failure:
        if reason.startswith(f.value):
            return f.value
    return reason.split(":")[0] or Failure.UNKNOWN.value


def upgraded(row: dict) -> dict:
    """`row` with today's columns: the failure kind, the outcome columns (from the reason text where the row
    predates them) and `decision_s` as a JSON list. A row that has them all is returned as it is."""
    if all(row.get(k) is not None for k in OPTIONAL_FIELDS) and str(row.get("decision_s") or "[").startswith("["):
        return row
    row = dict(row)
    if is_success(row):
        row["failure"] = ""
    elif not row.get("failure"):
        row["failure"] = old_failure_kind(row)
    if any(row.get(k) is None for k in OUTCOME_FIELDS):
        migrated = clean_outcome() if is_success(row) else outcome_from_text(row["failure"], row.get("reason") or "")
        row |= {k: v for k, v in migrated.items() if row.get(k) is None}
    if row.get("decision_s") is not None:
        row["decision_s"] = json.dumps(decision_seconds(row))
    return row


# ---------------------------------------------------------------------------- reading and writing
def _row_ok(row: dict) -> bool:
    """A complete, parsable row (a torn one has missing fields, a cut number or a cut JSON cell). Columns a row
    predates are absent from its file's header, so they are not missing."""
    try:
        if None in row or None in row.values():  # a cell missing, or one too many
            return False
        if any(row.get(k) is None for k in ROW_FIELDS if k not in LATER_OPTIONAL):
            return False
        for k in INT_FIELDS:
            int(row[k])
        for k in FLOAT_FIELDS:
            float(row[k])
        decision_seconds(row)
        for k in JSON_FIELDS[1:]:
            if not isinstance(json_list(row.get(k)), list):
                return False
        return str(row["success"]) in ("True", "False", "true", "false", "1", "0")
    except (KeyError, TypeError, ValueError):
        return False


EPISODES = RowFormat(
    name="episodes.csv",
    fields=ROW_FIELDS,
    key=lambda r: (int(r["objects"]), int(r["seed"])),
    valid=_row_ok,
    upgrade=lambda r: _with_later(upgraded(r)),
    what="episode",
)


def read_rows(path: Path) -> list[dict]:
    """The complete rows of an episodes CSV, with today's columns (`upgraded`); a torn or unparsable row is left
    out."""
    return EPISODES.read(path)


def _with_later(row: dict) -> dict:
    """`row` with the columns it predates (`LATER_FIELDS`: not scored when it was written) as ""."""
    missing = {k: "" for k in LATER_FIELDS if row.get(k) is None}
    return row | missing if missing else row


def repair(path: Path) -> list[dict]:
    """Bring an episodes CSV to today's header with only complete rows (dropping a torn last line with a
    warning); returns the rows. A file that needs no change is not rewritten."""
    return EPISODES.repair(path)
