"""The recognition benchmark's parts; `agents.evaluation.recon_bench` runs them (and re-exports their names).

`scoring` (settings, cameras, predictions, `score`, the ruler meshes), `rows` (scenes.csv: columns, status,
reading and appending through the run folder), `tables` (`summarize`, `compare_runs`, Markdown), `pictures`
(matplotlib figures of a scene)."""
