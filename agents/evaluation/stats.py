"""Success rates from episode rows, per (env, object count): Wilson intervals, steps, planning seconds per
decision (median, 90th percentile) and a table of why episodes failed (`failure_cause`)."""

from __future__ import annotations

import math
import re

import numpy as np

from agents.evaluation.episode import Failure

TRUE_STRINGS = ("True", "true", "1")


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial rate (SciPy's), (nan, nan) for no trials."""
    if n == 0:
        return (math.nan, math.nan)
    from scipy.stats import binomtest

    ci = binomtest(int(successes), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def dedupe(rows: list[dict]) -> list[dict]:
    """One row per episode (env, objects, seed): the last one written wins (a rerun after a crash)."""
    last: dict[tuple[str, int, int], dict] = {}
    for r in rows:
        last[(r.get("env", ""), int(r["objects"]), int(r["seed"]))] = r
    return [last[k] for k in sorted(last)]


def is_success(row: dict) -> bool:
    return str(row["success"]) in TRUE_STRINGS


def failure_of(row: dict) -> str:
    """The failure kind of a failed row: its `failure` column, or (rows written before it existed) the
    word before the first colon of its reason."""
    kind = row.get("failure") or ""
    if kind:
        return kind
    reason = row.get("reason") or ""
    for f in Failure:
        if reason.startswith(f.value):
            return f.value
    return reason.split(":")[0] or Failure.UNKNOWN.value


# ---------------------------------------------------------------------------- why episodes failed
# The stages a planner gives up at (the text after "no plan: "), as rows of the failure table; the ids and
# labels after them ("for 3 (beer bottle), 4 (mug)") are dropped so that episodes group.
NO_PLAN_STAGES = (
    "no executable grasp",
    "no executable pick-and-place for any obstacle",
    "no IK-feasible grasp trajectory for the target",
    "perception lost the target",
    "the target is no longer perceived",
    "perception returned no instances",
    "the planned sequence is done",
)
LOST_NOTE = "; perception lost "
_OBJECT = re.compile(r"^(?:object|obstacle) \d+ \((.*)\)$")  # an env body name: "object 3 (beer bottle)"
_INSTANCES = re.compile(r"\d+ \([^()]*(?:\([^()]*\)[^()]*)*\)(?:, \d+ \([^()]*(?:\([^()]*\)[^()]*)*\))*")
_COLLISION = re.compile(r"^collision: contact (?P<pairs>.*) during (?P<phase>[^()]*)$")
_ERROR = re.compile(r"^error: (?P<type>[A-Za-z_][\w.]*): ")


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
    """Free text with instance lists and numbers replaced, so that rows differing only in them group."""
    text = _INSTANCES.sub("…", text)
    return re.sub(r"\d+(?:\.\d+)?", "N", text).strip()


def _lost_kinds(note: str) -> list[str]:
    """The kinds of loss in a perception note "2 (flat: extents [...] m), 4 (empty mesh)": ["empty mesh", "flat"]."""
    kinds = set()
    for entry in _split_top(note, ", "):
        m = re.match(r"^\d+ \((.*)\)$", entry.strip())
        kinds.add(_generic((m.group(1) if m else entry).split(":")[0]))
    return sorted(kinds)


def _no_plan_stage(detail: str) -> str:
    main, _, lost = detail.partition(LOST_NOTE)
    stage = next((s for s in NO_PLAN_STAGES if main.startswith(s)), None) or _generic(main)
    return stage + (f"; perception lost: {', '.join(_lost_kinds(lost))}" if lost else "")


def _body(name: str) -> tuple[str, str | None]:
    """A body of a collision pair without its instance id (an object keeps its label), and the phase written
    beside a robot link that touched an object before the grasp ("robot/panda_leftfinger (during approach)")."""
    name = name.strip()
    m = re.match(r"^(.*) \(during ([^()]*)\)$", name)
    if m:
        return _body(m.group(1))[0], m.group(2)
    m = _OBJECT.match(name)
    return (m.group(1) if m else name), None


def _collision(reason: str) -> tuple[str, str]:
    m = _COLLISION.match(reason)
    if not m:
        return _generic(reason.removeprefix("collision:")), ""
    pairs, phases = set(), set()
    for pair in _split_top(m.group("pairs"), ", "):
        sides = _split_top(pair, " - ")
        bodies = [_body(s) for s in sides]
        pairs.add(" - ".join(b for b, _ in bodies))
        phases.add(next((ph for _, ph in bodies if ph), m.group("phase")))
    return ", ".join(sorted(pairs)), ", ".join(sorted(phases))


def failure_cause(row: dict) -> tuple[str, str, str]:
    """(kind, detail, phase) of a failed row, free of instance ids, so that episodes that failed the same way
    group: ("no plan", "no executable grasp", ""), ("collision", "bottle - side_table", "carry"),
    ("step limit", "last step: unreachable", ""), ("error", "RTreeError", "")."""
    kind, reason = failure_of(row), (row.get("reason") or "").strip()
    if kind == Failure.NO_PLAN:
        return kind, _no_plan_stage(reason.removeprefix("no plan:").strip()), ""
    if kind == Failure.COLLISION:
        return (kind, *_collision(reason))
    if kind == Failure.STEP_LIMIT:
        m = re.match(r"^step limit \((.*)\)$", reason)
        return kind, f"last step: {_generic(m.group(1))}" if m else "", ""
    if kind == Failure.TIME_LIMIT:
        return kind, "", ""
    if kind == Failure.ERROR:
        m = _ERROR.match(reason)
        return kind, m.group("type") if m else _generic(reason.removeprefix("error:")), ""
    return kind, _generic(reason), ""


def failure_table(rows: list[dict]) -> list[dict]:
    """Failed episodes grouped by `failure_cause`: count and share of all `rows`, largest first."""
    counts: dict[tuple[str, str, str], int] = {}
    for r in rows:
        if not is_success(r):
            key = failure_cause(r)
            counts[key] = counts.get(key, 0) + 1
    order = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return [{"failure": k, "detail": d, "phase": ph, "episodes": c, "fraction": c / len(rows)}
            for (k, d, ph), c in order]  # fmt: skip


def plan_s_quantiles(rows: list[dict]) -> tuple[float, float]:
    """(median, 90th percentile) of planning seconds per decision, over every decision of the rows
    (`decision_s`); rows written before that field count with their episode mean (`mean_plan_s`).
    nan when no episode decided anything."""
    times: list[float] = []
    for r in rows:
        if r.get("decision_s"):
            times += [float(x) for x in str(r["decision_s"]).split()]
        elif r.get("decisions") in (None, "") or int(r["decisions"]) > 0:
            times.append(float(r["mean_plan_s"]))
    if not times:
        return (math.nan, math.nan)
    return float(np.median(times)), float(np.percentile(times, 90))


def summarize(rows: list[dict]) -> list[dict]:
    """Per (env, object count): success rate with a Wilson 95% interval, mean steps, planning seconds per
    decision (mean, median, p90), failures by kind and the failure table."""
    rows = dedupe(rows)
    out = []
    for env, n in sorted({(r.get("env", ""), int(r["objects"])) for r in rows}):
        rs = [r for r in rows if r.get("env", "") == env and int(r["objects"]) == n]
        k = sum(is_success(r) for r in rs)
        lo, hi = wilson(k, len(rs))
        reasons: dict[str, int] = {}
        for r in rs:
            if not is_success(r):
                key = failure_of(r)
                reasons[key] = reasons.get(key, 0) + 1
        median, p90 = plan_s_quantiles(rs)
        out.append(
            {
                "env": env,
                "objects": n,
                "episodes": len(rs),
                "successes": k,
                "success_rate": k / len(rs),
                "ci95_low": lo,
                "ci95_high": hi,
                "mean_steps": float(np.mean([float(r["steps"]) for r in rs])),
                "mean_plan_s_per_decision": float(np.mean([float(r["mean_plan_s"]) for r in rs])),
                "plan_s_per_decision_median": None if math.isnan(median) else median,  # None: no decisions
                "plan_s_per_decision_p90": None if math.isnan(p90) else p90,
                "failure_reasons": reasons,
                "failure_table": failure_table(rs),
            }
        )
    return out
