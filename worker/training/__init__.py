"""Training with SB3 SAC + HER: callbacks, sinks, the replay buffer's checkpoints, the training and evaluation
functions. The configs they take live in the domain package (``jobs.config``, ``jobs.evaluation``).

Imports ``envs`` and ``jobs``; knows nothing of HTTP or the database (those plug in through the sinks).
"""
