"""Success rates from episode rows, per (env, object count): Wilson intervals, steps, planning seconds per
decision (median, 90th percentile) and a table of why episodes failed (`failure_cause`)."""

from __future__ import annotations

import math

import numpy as np

from agents.agent import NoPlanStage
from agents.evaluation.results import TRUE_STRINGS, decision_seconds, is_success, json_list, upgraded
from agents.evaluation.rows import Failure

__all__ = [
    "NO_PLAN_STAGES",
    "TRUE_STRINGS",
    "dedupe",
    "failure_cause",
    "failure_of",
    "failure_table",
    "is_success",
    "plan_s_quantiles",
    "summarize",
    "wilson",
]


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


def failure_of(row: dict) -> str:
    """The failure kind of a failed row (its `failure` column; rows written before it are migrated)."""
    return upgraded(row)["failure"] or Failure.UNKNOWN.value


# ---------------------------------------------------------------------------- why episodes failed
# The stages a planner gives up at, as rows of the failure table (`NoPlanStage`'s values).
NO_PLAN_STAGES = tuple(s.value for s in NoPlanStage)


def _no_plan_detail(row: dict) -> str:
    stage = row["stage"]
    if stage == NoPlanStage.STEP_FAILED:
        stage = f"{stage} ({row['last_step']})"
    lost = json_list(row["lost"])
    return stage + (f"; perception lost: {', '.join(lost)}" if lost else "")


def _collision_detail(row: dict) -> tuple[str, str]:
    pairs = json_list(row["pairs"])
    return ", ".join(sorted({f"{a} - {b}" for a, b, _ in pairs})), ", ".join(sorted({ph for _, _, ph in pairs}))


def failure_cause(row: dict) -> tuple[str, str, str]:
    """(kind, detail, phase) of a failed row from its outcome columns (ids are not in them), so that episodes
    that failed the same way group: ("no plan", "no executable grasp", ""), ("collision", "bottle - side_table",
    "carry"), ("step limit", "last step: unreachable", ""), ("error", "RTreeError", "")."""
    row = upgraded(row)
    kind = row["failure"] or Failure.UNKNOWN.value
    if kind == Failure.NO_PLAN:
        return kind, _no_plan_detail(row), ""
    if kind == Failure.COLLISION:
        return (kind, *_collision_detail(row))
    if kind == Failure.STEP_LIMIT:
        return kind, f"last step: {row['last_step'] or 'ok'}", ""
    if kind == Failure.TIME_LIMIT:
        return kind, "", ""
    reason = (row.get("reason") or "").strip()
    if kind == Failure.ERROR:  # an error recorded without its type (a worker's death): the words
        return kind, row["error_type"] or reason.removeprefix("error:").strip(), ""
    return kind, reason, ""


def failure_table(rows: list[dict]) -> list[dict]:
    """Failed episodes grouped by `failure_cause`: count and share of all `rows`, largest first."""
    counts: dict[tuple[str, str, str], int] = {}
    for r in rows:
        if not is_success(r):
            key = failure_cause(r)
            counts[key] = counts.get(key, 0) + 1
    order = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))
    return [
        {"failure": k, "detail": d, "phase": ph, "episodes": c, "fraction": c / len(rows)} for (k, d, ph), c in order
    ]


def plan_s_quantiles(rows: list[dict]) -> tuple[float, float]:
    """(median, 90th percentile) of planning seconds per decision, over every decision of the rows
    (`decision_s`); rows written before that field count with their episode mean (`mean_plan_s`).
    nan when no episode decided anything."""
    times: list[float] = []
    for r in rows:
        if decision_seconds(r):
            times += decision_seconds(r)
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
