"""Deterministic actions of a trained SAC policy without SB3's per-call overhead (evaluation only).

``SAC.predict`` checks and converts the observation, builds a dict of tensors, runs the actor through its
feature extractor and unscales the action: 1.37 ms per call against 0.18 ms for the actor's layers themselves
(2 x 256, one thread, measured with training beside); in ``bench/eval_speed.py`` on an idle machine it costs
about half a joint-position env step. ``FastPolicy`` does the same arithmetic directly: the observation's
entries flattened in the order of SB3's ``CombinedExtractor`` (the Dict space's keys), the actor's
``latent_pi`` and ``mu`` (after the standardisation of a ``NormalizingExtractor``), then ``tanh`` (SAC's squashing) and the Box's unscaling. It takes only the policies it
can reproduce exactly (a ``MultiInputPolicy`` over Box entries with a flatten-only extractor); others get
``SAC.predict`` itself. ``tests/worker/test_evaluation.py`` checks it against ``predict``.
"""

from __future__ import annotations

import numpy as np
import torch
from gymnasium import spaces


class FastPolicy:
    def __init__(self, model) -> None:
        self.model = model
        policy = model.policy
        actor = policy.actor
        obs_space = policy.observation_space
        self.keys = list(obs_space.spaces) if isinstance(obs_space, spaces.Dict) else None
        extractor = type(actor.features_extractor).__name__
        ok = (self.keys is not None and all(isinstance(s, spaces.Box) for s in obs_space.spaces.values())
              and extractor in ("CombinedExtractor", "NormalizingExtractor") and type(actor).__name__ == "Actor" and not getattr(actor, "use_sde", False)
              and all(type(m).__name__ == "Flatten" for m in actor.features_extractor.extractors.values()))
        self.fast = ok
        self.latent_pi, self.mu = actor.latent_pi, actor.mu
        # NormalizingExtractor (worker.training.demo_sac): the same flattening, then its standardisation
        self.normalize = actor.features_extractor if extractor == "NormalizingExtractor" else None
        box = policy.action_space
        self.low, self.high = box.low.astype(np.float32), box.high.astype(np.float32)

    def predict(self, obs, deterministic: bool = True):
        if not (self.fast and deterministic):
            return self.model.predict(obs, deterministic=deterministic)
        flat = np.concatenate([np.asarray(obs[k], dtype=np.float32).ravel() for k in self.keys])
        with torch.no_grad():
            x = torch.from_numpy(flat)[None]
            if self.normalize is not None:
                x = self.normalize.standardize(x)
            scaled = torch.tanh(self.mu(self.latent_pi(x))).numpy()[0]
        action = self.low + 0.5 * (scaled + 1.0) * (self.high - self.low)
        return np.clip(action, self.low, self.high), None
