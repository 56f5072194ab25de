"""The HTTP service: settings, the FastAPI app (routes over per-resource services, schemas per resource).
``dualarm serve``, the live replay server and the HTTP client's commands are the command's (``dualarm/``).

The API process never imports torch or stable-baselines3, and nothing here imports ``worker``: work that needs
them runs in a worker (``tests/test_layers.py``, ``tests/app/test_service_api.py``).
"""
