"""Success rates from episode rows: Wilson intervals, steps, planning time and failure kinds per object count."""

from __future__ import annotations

import math

import numpy as np

from agents.evaluation.episode import Failure

TRUE_STRINGS = ("True", "true", "1")


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial rate."""
    if n == 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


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
