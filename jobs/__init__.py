"""The domain: what a job is, below both the API (``app/``) and the workers (``worker/``).

- ``jobs.vocabulary``: every closed set of names (job kinds and statuses, presets, evaluation kinds, model
  choices, axes, sort columns, sweep grid keys), each defined once; lists come from ``typing.get_args``.
- ``jobs.config``: the training config and the presets (``jobs/presets/*.toml``).
- ``jobs.evaluation``: the evaluation config.
- ``jobs.artifacts``: where a run's and an evaluation's files live in the artifact store.
- ``jobs.outcomes``: what a job process reports to its worker.
- ``jobs.validation``: a job config's validation (errors that name the field, the value and what is allowed);
  ``storage.enqueue`` queues what it accepted.

Nothing here imports torch, SB3, FastAPI, viser or a database (the API process imports it; tests/test_layers.py
checks): the domain imports only ``envs`` (the env's config), and the storage layer sits above it. This file
imports nothing, so that importing one module of it never pulls in the rest.
"""
