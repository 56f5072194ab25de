"""The domain: what a job is, below both the API (``app/``) and the workers (``worker/``).

- ``jobs.vocabulary``: every closed set of names (job kinds and statuses, presets, evaluation kinds, model
  choices, axes, sort columns, sweep grid keys), each defined once; lists come from ``typing.get_args``.
- ``jobs.config``: the training config and the presets (``jobs/presets/*.toml``).
- ``jobs.evaluation``: the evaluation config.
- ``jobs.artifacts``: where a run's and an evaluation's files live in the artifact store.
- ``jobs.outcomes``: what a job process reports to its worker.
- ``jobs.enqueue``: validation (errors that name the field, the value and what is allowed) and queueing.

Nothing here imports torch, SB3, FastAPI or viser (the API process imports it). ``jobs.vocabulary``,
``jobs.artifacts`` and ``jobs.outcomes`` import nothing of the project: the storage layer may use them.
This file imports nothing, so that importing one of those never pulls in the rest.
"""
