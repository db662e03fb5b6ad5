"""Success rates from episode rows: Wilson intervals, steps, planning time and failure kinds per object count."""

from __future__ import annotations

import math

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
    """One row per episode (objects, seed): the last one written wins (a rerun after a crash)."""
    last: dict[tuple[int, int], dict] = {}
    for r in rows:
        last[(int(r["objects"]), int(r["seed"]))] = r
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


def summarize(rows: list[dict]) -> list[dict]:
    """Success rate with a Wilson 95% interval, mean steps and planning time, per object count."""
    rows = dedupe(rows)
    out = []
    for n in sorted({int(r["objects"]) for r in rows}):
        rs = [r for r in rows if int(r["objects"]) == n]
        k = sum(is_success(r) for r in rs)
        lo, hi = wilson(k, len(rs))
        reasons: dict[str, int] = {}
        for r in rs:
            if not is_success(r):
                key = failure_of(r)
                reasons[key] = reasons.get(key, 0) + 1
        out.append(
            {
                "objects": n,
                "episodes": len(rs),
                "successes": k,
                "success_rate": k / len(rs),
                "ci95_low": lo,
                "ci95_high": hi,
                "mean_steps": float(np.mean([float(r["steps"]) for r in rs])),
                "mean_plan_s_per_decision": float(np.mean([float(r["mean_plan_s"]) for r in rs])),
                "failure_reasons": reasons,
            }
        )
    return out
