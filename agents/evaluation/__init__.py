"""Rollouts and measurement: one episode (`episode`), where episodes run (`backends`), rows on disk
(`results`), success statistics (`stats`), the `eval` run folder (`evaluate`), step pictures
(`pictures`) and the recognition benchmark (`recon_bench`)."""

from agents.evaluation.backends import BACKENDS, run_specs
from agents.evaluation.episode import ROW_FIELDS, TIMING_FIELDS, EpisodeSpec, Failure, run_episode
from agents.evaluation.evaluate import EvalSettings, run_eval
from agents.evaluation.results import read_rows
from agents.evaluation.stats import summarize, wilson

__all__ = [
    "BACKENDS",
    "ROW_FIELDS",
    "TIMING_FIELDS",
    "EpisodeSpec",
    "EvalSettings",
    "Failure",
    "read_rows",
    "run_episode",
    "run_eval",
    "run_specs",
    "summarize",
    "wilson",
]
