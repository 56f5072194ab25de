"""Queue consumers: a worker claims jobs, runs each (training or evaluation) in a spawned child process, renews its
lease and settles the job from the child's outcome (``jobs.outcomes``); docs/QUEUE.md."""
