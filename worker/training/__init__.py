"""Training with SB3 SAC + HER: validated configs, presets, callbacks, sinks and the training function.

Imports ``envs``; knows nothing of HTTP or the database (those plug in through the sinks).
"""

from worker.training.config import PRESET_NAMES, Preset, TrainConfig, load_preset

__all__ = ["PRESET_NAMES", "Preset", "TrainConfig", "load_preset"]
