"""Rollouts and measurement: one episode (`episode`), where episodes run (`backends`), the run folder both
`eval` and `recon-bench` write (`run_folder`: lock, identity check, resume, row repair, atomic writes, versions),
what an episode row is (`rows`, `results`), success statistics (`stats`), the `eval` run (`evaluate`), step
pictures (`pictures`), the recognition benchmark (`recon_bench`, its parts in `bench`) and the named evaluation
protocols with their published scenes (`protocols`)."""

from agents.evaluation.backends import BACKENDS, run_specs
from agents.evaluation.episode import ROW_FIELDS, TIMING_FIELDS, EpisodeSpec, Failure, run_episode
from agents.evaluation.evaluate import EvalSettings, run_eval
from agents.evaluation.protocols import PROTOCOLS, Protocol, ProtocolError, get_protocol
from agents.evaluation.results import read_rows
from agents.evaluation.stats import failure_cause, failure_table, summarize, wilson

__all__ = [
    "BACKENDS",
    "PROTOCOLS",
    "ROW_FIELDS",
    "TIMING_FIELDS",
    "EpisodeSpec",
    "EvalSettings",
    "Failure",
    "Protocol",
    "ProtocolError",
    "failure_cause",
    "failure_table",
    "get_protocol",
    "read_rows",
    "run_episode",
    "run_eval",
    "run_specs",
    "summarize",
    "wilson",
]
