"""Queue consumers: claim jobs, run training and evaluation in child processes (see the worker issue)."""
