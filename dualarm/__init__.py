"""The ``dualarm`` command: the top of the house, the one place that may import every layer (the service in
``app/``, the workers and training in ``worker/``, the environment in ``envs/``)."""
