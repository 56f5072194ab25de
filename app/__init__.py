"""The service: settings, CLI, and (from later issues) the FastAPI app and the replay server.

The API process never imports torch or stable-baselines3; work that needs them runs in a worker.
"""
