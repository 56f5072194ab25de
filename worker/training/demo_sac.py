"""SAC that uses the oracle's demonstrations as demonstrations (the training options of docs/TRAINING.md,
"Demonstrations"); with every option off it is SB3's SAC step for step.

- **Own buffer, share of every batch** (``demo_batch_share``; RLPD, Ball et al. 2023: symmetric sampling): the
  demonstrations live in a HER buffer of their own (relabelled like the policy's), and that share of every gradient
  batch is drawn from it, so their weight does not fade as the policy's buffer fills.
- **Behaviour cloning with the Q-filter** (``bc_weight``; Nair et al. 2018): on the demonstration rows of a batch
  the actor's loss gains ``bc_weight * sum_i (pi(s)_i - a_i)^2`` (pi's deterministic action), kept only where the
  critic prefers the demonstrated action, ``min Q(s, a_demo) > min Q(s, pi(s))``. With BC on, SAC's own actor term
  is divided by the batch's mean |Q| (detached, at least 1; TD3+BC, Fujimoto and Gu 2021), so that ``bc_weight``
  is a ratio that does not change with the reward scale or gamma.
- **Cloning the sampled action** (``bc_on_samples``): the cloning term on the actor's sampled (reparameterised)
  action instead of its mean, so that its squared error also counts the policy's noise (its expectation is the
  mean's error plus the noise's variance) and the cloning narrows the exploration noise on demonstration states
  too. With the mean alone the noise is free there: measured on a variable-impedance run (24 actions) at 10k env
  steps, the pre-tanh standard deviation was 0.4-7 per action dimension, i.e. saturated, bang-bang exploration.
- **BC pretraining** (``bc_pretrain_steps``): that many gradient steps of the cloning term alone on demonstration
  batches before the first online step, so that the first episodes are the cloned policy's.
- **Labelled states** (``dagger_rounds``; DAgger, Ross et al. 2011): states the cloned policy visited, each with the
  oracle's action there (``attach_labels``; made by ``worker.training.train``). They are cloned beside the
  demonstrations, in pretraining and in the cloning term, in proportion to their number (a labelled state weighs
  what a demonstration state does); they never reach the critics (the executed action was the policy's).
- **An anchor to the source policy** (``anchor_weight``; a fine-tune's, ``init_from_run``): the actor's loss gains
  ``anchor_weight * sum_i (pi(s)_i - pi_source(s)_i)^2`` on every row of the batch (both deterministic actions; the
  source's actor is a frozen copy, with its own input statistics, attached by ``attach_source``), with SAC's term
  divided by the batch's mean |Q| as with BC, so that the weight is a ratio again. It keeps a fine-tune's actor near
  the policy it starts from while the critics learn the new setting's values (the cloning term's form, toward the
  source policy instead of the oracle). With a source attached, the mean squared action gap to it is kept per
  training phase (``last_source_action_gap``), anchored or not.
- **LayerNorm in the critics** (``critic_layer_norm``; RLPD) and **observation standardisation**
  (``normalize_observations``): built into the policy class (``DemoPolicy``, ``NormalizingExtractor``), so that a
  saved zip holds them and ``stable_baselines3.SAC.load`` alone predicts with them.

Only public SB3 interfaces are used: ``SAC.train`` is overridden as a whole (the same update, in the same order).
What the extra terms did is kept in ``self.demo_stats`` (means over the last ``train`` call) for the metric sink.
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import SAC
from stable_baselines3.common.buffers import DictReplayBufferSamples
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import CombinedExtractor, create_mlp
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.sac.policies import Actor, MultiInputPolicy
from torch import nn
from torch.nn import functional as F

NORM_CLIP = 5.0  # standardised inputs are clipped to +-5 sigma (as HER's baselines normaliser)
NORM_EPS = 1e-4  # added to the variance: a feature that never moves (the desired goal) maps to ~0, not to inf


class NormalizingExtractor(CombinedExtractor):
    """SB3's ``CombinedExtractor`` (each Box entry flattened, concatenated in the Dict's key order) with a running
    per-feature standardisation in front: ``clip((x - mean) / sqrt(var + eps), +-5)``. The statistics are buffers
    (saved in the zip with the weights) and change only through ``update`` (Welford/Chan merge of a batch)."""

    def __init__(self, observation_space: spaces.Dict) -> None:
        super().__init__(observation_space)
        dim = int(sum(int(np.prod(s.shape)) for s in observation_space.spaces.values()))
        self.register_buffer("obs_mean", th.zeros(dim))
        self.register_buffer("obs_var", th.ones(dim))
        self.register_buffer("obs_count", th.zeros(()))

    def flatten(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return th.cat([self.extractors[k](observations[k]) for k in self.extractors], dim=1)

    def standardize(self, x: th.Tensor) -> th.Tensor:
        return th.clamp((x - self.obs_mean) / th.sqrt(self.obs_var + NORM_EPS), -NORM_CLIP, NORM_CLIP)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        return self.standardize(self.flatten(observations))

    @th.no_grad()
    def update(self, observations: dict[str, th.Tensor]) -> None:
        x = self.flatten(observations).to(self.obs_mean.dtype)
        n = float(x.shape[0])
        if n == 0:
            return
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        total = self.obs_count + n
        delta = batch_mean - self.obs_mean
        new_mean = self.obs_mean + delta * n / total
        m2 = self.obs_var * self.obs_count + batch_var * n + delta**2 * self.obs_count * n / total
        self.obs_mean.copy_(new_mean)
        self.obs_var.copy_(m2 / total)
        self.obs_count.copy_(total)


def _layer_norm_q_network(in_dim: int, net_arch: list[int], activation_fn: type[nn.Module]) -> nn.Sequential:
    return nn.Sequential(*create_mlp(in_dim, 1, net_arch, activation_fn, post_linear_modules=[nn.LayerNorm]))


class ResidualJointActor(Actor):
    """SAC's actor for absolute joint targets, parametrised around the current configuration (``joint_residual``).

    The action is still the absolute target ``a = (q_target - q_home) / band`` (the env's, the paper's q_desired);
    what changes is the network's form: the Gaussian's mean (before tanh) is ``atanh((q - q_home) / band)`` (the
    target that holds the arm where it is, from the observation's own q) plus ``scale`` times the network's output,
    and its standard deviation is ``scale`` times the network's. With ``scale = dq_max / band`` one unit of the
    network's output is 0.05 rad, as in the delta form, instead of 1 rad: the same relative fitting error moves
    the end-effector 20 times less. ``spec``: ``index`` (the flattened observation's q entries, actor's order),
    ``q_scale`` (the observation's q = q_rad / q_scale), ``q_home`` and ``band`` (rad), ``scale``."""

    def __init__(self, *args: Any, residual: dict, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.residual = dict(residual)
        self.register_buffer("res_index", th.as_tensor(residual["index"], dtype=th.long), persistent=False)
        self.register_buffer("res_q_home", th.as_tensor(residual["q_home"], dtype=th.float32), persistent=False)

    def _hold_target(self, obs: dict[str, th.Tensor]) -> th.Tensor:
        q = obs["observation"].index_select(1, self.res_index) * float(self.residual["q_scale"])
        a0 = (q - self.res_q_home) / float(self.residual["band"])
        return th.atanh(th.clamp(a0, -0.999, 0.999))

    def get_action_dist_params(self, obs):
        mean, log_std, kwargs = super().get_action_dist_params(obs)
        scale = float(self.residual["scale"])
        return self._hold_target(obs) + scale * mean, log_std + float(np.log(scale)), kwargs

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "residual": self.residual}


class DemoPolicy(MultiInputPolicy):
    """``MultiInputPolicy`` whose critics may hold a LayerNorm after each hidden layer (``critic_layer_norm``) and
    whose actor may be the ``ResidualJointActor`` (``joint_residual``: its spec)."""

    def __init__(self, *args: Any, critic_layer_norm: bool = False, joint_residual: dict | None = None, **kwargs: Any) -> None:
        self.critic_layer_norm = critic_layer_norm  # read by make_critic/make_actor, which the base __init__ calls
        self.joint_residual = joint_residual
        super().__init__(*args, **kwargs)

    def make_actor(self, features_extractor=None) -> Actor:
        if not self.joint_residual:
            return super().make_actor(features_extractor)
        actor_kwargs = self._update_features_extractor(self.actor_kwargs, features_extractor)
        return ResidualJointActor(**actor_kwargs, residual=self.joint_residual).to(self.device)

    def make_critic(self, features_extractor=None) -> ContinuousCritic:
        critic = super().make_critic(features_extractor)
        if self.critic_layer_norm:
            in_dim = critic.q_networks[0][0].in_features  # features + action
            for idx in range(critic.n_critics):
                q_net = _layer_norm_q_network(in_dim, self.critic_kwargs["net_arch"], self.critic_kwargs["activation_fn"])
                q_net = q_net.to(self.device)
                critic.add_module(f"qf{idx}", q_net)  # replaces the plain network of the same name
                critic.q_networks[idx] = q_net
        return critic

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data["critic_layer_norm"] = self.critic_layer_norm
        data["joint_residual"] = self.joint_residual
        return data



def _cat_samples(a: DictReplayBufferSamples, b: DictReplayBufferSamples) -> DictReplayBufferSamples:
    def cat(x, y):
        if x is None:
            return None
        if isinstance(x, dict):
            return {k: th.cat([x[k], y[k]]) for k in x}
        return th.cat([x, y])
    return DictReplayBufferSamples(*(cat(x, y) for x, y in zip(a, b)))


class CountingSAC(SAC):
    """SB3's ``SAC``, counting its gradient steps in a public attribute, ``gradient_steps_done`` (saved with the
    model; a resumed run sets it from its checkpoint's counters). Every run's algorithm is one of these."""

    gradient_steps_done = 0

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        super().train(gradient_steps, batch_size)
        self.gradient_steps_done += gradient_steps


class DemoSAC(CountingSAC):
    """SB3 ``SAC`` with a demonstration buffer, a batch share, Q-filtered BC and BC pretraining (module docstring).

    ``demo_buffer`` (a ``HerReplayBuffer`` like the policy's) is set after construction (``attach_demonstrations``)
    and is not saved with the model (the run's checkpoint stores it beside).
    """

    def __init__(self, *args: Any, demo_batch_share: float = 0.0, bc_weight: float = 0.0, q_filter: bool = True,
                 bc_pretrain_steps: int = 0, bc_on_samples: bool = False, actor_freeze_steps: int = 0,
                 anchor_weight: float = 0.0, **kwargs: Any) -> None:
        self.demo_batch_share = float(demo_batch_share)
        self.anchor_weight = float(anchor_weight)
        self.source_actor: Actor | None = None  # a fine-tune's source actor, frozen (attach_source)
        self.actor_freeze_steps = int(actor_freeze_steps)
        self.bc_on_samples = bool(bc_on_samples)
        self.bc_weight = float(bc_weight)
        self.q_filter = bool(q_filter)
        self.bc_pretrain_steps = int(bc_pretrain_steps)
        self.demo_buffer = None
        self.labels = None  # LabelledStates (worker.training.demonstrations), or None
        self.demo_stats: dict[str, float] = {}
        # -mean log pi(a|s) of the actor's sampled actions over the last training phase (None before one):
        # written per training episode (worker.training.callbacks.EpisodeMetrics), not only at evaluations
        self.last_policy_entropy: float | None = None
        # sum_i (pi(s)_i - pi_source(s)_i)^2 of the deterministic actions, batch mean over the last training phase
        # (None without a source or before a phase in which the actor learned)
        self.last_source_action_gap: float | None = None
        self.bc_pretrained = False
        super().__init__(*args, **kwargs)

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["demo_buffer", "demo_stats", "labels", "last_policy_entropy",
                                                  "source_actor", "last_source_action_gap"]

    def attach_demonstrations(self, buffer) -> None:
        self.demo_buffer = buffer

    def attach_source(self, actor: Actor) -> None:
        """A fine-tune's source actor (its input statistics included): a frozen copy is kept, which the anchor term
        pulls toward and the action gap is measured against. Not saved with the model (the run's source is in its
        config: a resumed run attaches it again)."""
        source = copy.deepcopy(actor).to(self.device)
        source.optimizer = None  # never stepped
        source.set_training_mode(False)
        for p in source.parameters():
            p.requires_grad_(False)
        self.source_actor = source

    def attach_labels(self, labels) -> None:
        """The labelled states (``LabelledStates``) the cloning reads beside the demonstrations; the same object is
        read at every step, so labels added to it later count from then on."""
        self.labels = labels

    # --- batches --------------------------------------------------------------------------------

    def _demo_rows(self, batch_size: int) -> int:
        if self.demo_buffer is None or self.demo_batch_share <= 0:
            return 0
        return min(batch_size - 1, int(round(self.demo_batch_share * batch_size)))

    def sample_batch(self, batch_size: int) -> tuple[DictReplayBufferSamples, int]:
        """A gradient batch: the first ``n_demo`` rows from the demonstrations, the rest from the policy's buffer.
        Returns the batch and ``n_demo``."""
        n_demo = self._demo_rows(batch_size)
        own = self.replay_buffer.sample(batch_size - n_demo)
        if n_demo == 0:
            return own, 0
        return _cat_samples(self.demo_buffer.sample(n_demo), own), n_demo

    def normalizers(self) -> list[NormalizingExtractor]:
        """The standardising extractors of the actor, critic and target critic (one each), updated together."""
        return [m for m in self.policy.modules() if isinstance(m, NormalizingExtractor)]

    def _update_normalizers(self, observations: dict[str, th.Tensor]) -> None:
        for normalizer in self.normalizers():
            normalizer.update(observations)

    # --- behaviour cloning ----------------------------------------------------------------------

    def _bc_error(self, mean: th.Tensor, log_std: th.Tensor, actions: th.Tensor,
                  logs: dict[str, list[float]] | None = None) -> th.Tensor:
        """Per-row squared error (summed over the action's components) of the actor's action, from its pre-tanh
        ``mean`` and ``log_std`` (``actor.get_action_dist_params``): the mean's, or with ``bc_on_samples`` a
        reparameterised sample's (``tanh(mean + std * noise)``, SB3's squashed Gaussian), whose gradient reaches
        the noise's scale too. ``logs``: the noise's mean pre-tanh log std on these rows."""
        if logs is not None:
            logs["policy_log_std"].append(log_std.mean().item())
        u = mean + log_std.exp() * th.randn_like(mean) if self.bc_on_samples else mean
        return ((th.tanh(u) - actions) ** 2).sum(dim=1)

    def _label_rows(self, rows: int, of_total: bool) -> int:
        """How many labelled states go with ``rows`` demonstration rows so that both weigh by their number: of a
        batch of ``rows`` (``of_total``, pretraining), or added to ``rows`` demonstration rows (the cloning term)."""
        n_labels = len(self.labels) if self.labels is not None else 0
        if n_labels == 0 or rows == 0:
            return 0
        n_demo = max(1, self.demo_buffer.size() * self.demo_buffer.n_envs) if self.demo_buffer is not None else 1
        if of_total:
            return min(rows - 1, int(round(rows * n_labels / (n_labels + n_demo))))
        return int(round(rows * n_labels / n_demo))

    def _with_labels(self, observations: dict[str, th.Tensor], actions: th.Tensor,
                     n_labels: int) -> tuple[dict[str, th.Tensor], th.Tensor]:
        """``observations`` and ``actions`` with ``n_labels`` labelled states (uniformly drawn) appended."""
        if n_labels == 0:
            return observations, actions
        idx = np.random.randint(0, len(self.labels), size=n_labels)
        extra = {k: th.as_tensor(v[idx], device=self.device) for k, v in self.labels.observations.items()}
        return ({k: th.cat([observations[k], extra[k].to(observations[k].dtype)]) for k in observations},
                th.cat([actions, th.as_tensor(self.labels.actions[idx], device=self.device, dtype=actions.dtype)]))

    def pretrain_bc(self, steps: int, batch_size: int) -> float:
        """``steps`` gradient steps of the cloning term alone on demonstration batches (with labelled states in
        proportion, where there are any); returns the last loss."""
        self.policy.set_training_mode(True)
        loss_value = float("nan")
        for _ in range(steps):
            n_labels = self._label_rows(batch_size, of_total=True)
            data = self.demo_buffer.sample(batch_size - n_labels)
            observations, actions = self._with_labels(data.observations, data.actions, n_labels)
            if self.normalizers():
                self._update_normalizers(observations)
            mean, log_std, _ = self.actor.get_action_dist_params(observations)
            loss = self._bc_error(mean, log_std, actions).mean()
            self.actor.optimizer.zero_grad()
            loss.backward()
            self.actor.optimizer.step()
            loss_value = loss.item()
        self.policy.set_training_mode(False)
        return loss_value

    # --- the update -----------------------------------------------------------------------------

    def train(self, gradient_steps: int, batch_size: int = 64) -> None:
        """SAC's update (entropy, critics, actor, target), with the demonstration rows and terms; logs the means."""
        if self.anchor_weight > 0 and self.source_actor is None:
            raise ValueError(f"anchor_weight={self.anchor_weight:g} needs the source policy's actor (attach_source: "
                             "a fine-tune's, init_from_run)")
        if self.bc_pretrain_steps and not self.bc_pretrained and self.demo_buffer is not None:
            self.demo_stats["bc_pretrain_loss"] = self.pretrain_bc(self.bc_pretrain_steps, batch_size)
            self.bc_pretrained = True
        self.policy.set_training_mode(True)
        optimizers = [self.actor.optimizer, self.critic.optimizer]
        if self.ent_coef_optimizer is not None:
            optimizers += [self.ent_coef_optimizer]
        self._update_learning_rate(optimizers)

        normalize = bool(self.normalizers())
        logs: dict[str, list[float]] = {k: [] for k in ("ent_coef", "actor_loss", "critic_loss", "bc_loss", "policy_log_std",
                                                       "q_filter_accept", "q_demo", "q_pi_demo", "actor_frozen",
                                                       "anchor_loss")}
        entropies: list[float] = []
        gaps: list[float] = []
        for gradient_step in range(gradient_steps):
            data, n_demo = self.sample_batch(batch_size)
            # actor_freeze_steps: the run's first gradient steps move the critics only (a fine-tune's critics
            # learn the new setting's values before the actor, its entropy and the input statistics follow them)
            frozen = self.gradient_steps_done + gradient_step < self.actor_freeze_steps
            logs["actor_frozen"].append(float(frozen))
            if normalize and not frozen:
                self._update_normalizers(data.observations)
            if self.use_sde:
                self.actor.reset_noise()
            if frozen:
                ent_coef = self._current_ent_coef()
                logs["ent_coef"].append(ent_coef.item())
                logs["critic_loss"].append(self._critic_step(data, ent_coef))
            else:
                actions_pi, log_prob = self.actor.action_log_prob(data.observations)
                log_prob = log_prob.reshape(-1, 1)
                entropies.append(-log_prob.mean().item())
                ent_coef = self._entropy_step(log_prob)
                logs["ent_coef"].append(ent_coef.item())
                logs["critic_loss"].append(self._critic_step(data, ent_coef))
                logs["actor_loss"].append(self._actor_step(data, n_demo, actions_pi, log_prob, ent_coef, logs, gaps))
            if gradient_step % self.target_update_interval == 0:
                polyak_update(self.critic.parameters(), self.critic_target.parameters(), self.tau)
                polyak_update(self.batch_norm_stats, self.batch_norm_stats_target, 1.0)

        self.gradient_steps_done += gradient_steps
        self.demo_stats.update({k: float(np.mean(v)) for k, v in logs.items() if v})
        if entropies:
            self.last_policy_entropy = float(np.mean(entropies))
        if gaps:
            self.last_source_action_gap = float(np.mean(gaps))
        self.logger.record("train/n_updates", self.gradient_steps_done, exclude="tensorboard")
        for key in ("ent_coef", "actor_loss", "critic_loss"):
            if logs[key]:  # no actor loss while the actor is frozen
                self.logger.record(f"train/{key}", self.demo_stats[key])

    def _current_ent_coef(self) -> th.Tensor:
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return self.ent_coef_tensor
        return th.exp(self.log_ent_coef.detach())

    def _entropy_step(self, log_prob: th.Tensor) -> th.Tensor:
        """The entropy coefficient for this step (after its own update, where it is learned)."""
        if self.ent_coef_optimizer is None or self.log_ent_coef is None:
            return self.ent_coef_tensor
        ent_coef = self._current_ent_coef()
        ent_coef_loss = -(self.log_ent_coef * (log_prob + self.target_entropy).detach()).mean()
        self.ent_coef_optimizer.zero_grad()
        ent_coef_loss.backward()
        self.ent_coef_optimizer.step()
        return ent_coef

    def _critic_step(self, data: DictReplayBufferSamples, ent_coef: th.Tensor) -> float:
        """One step of the critics toward the soft Bellman target; their loss."""
        discounts = data.discounts if data.discounts is not None else self.gamma
        with th.no_grad():
            next_actions, next_log_prob = self.actor.action_log_prob(data.next_observations)
            next_q = th.cat(self.critic_target(data.next_observations, next_actions), dim=1)
            next_q, _ = th.min(next_q, dim=1, keepdim=True)
            next_q = next_q - ent_coef * next_log_prob.reshape(-1, 1)
            target_q = data.rewards + (1 - data.dones) * discounts * next_q
        current_q = self.critic(data.observations, data.actions)
        critic_loss = 0.5 * sum(F.mse_loss(q, target_q) for q in current_q)
        self.critic.optimizer.zero_grad()
        critic_loss.backward()
        self.critic.optimizer.step()
        return critic_loss.item()

    def _actor_step(self, data: DictReplayBufferSamples, n_demo: int, actions_pi: th.Tensor, log_prob: th.Tensor,
                    ent_coef: th.Tensor, logs: dict[str, list[float]], gaps: list[float]) -> float:
        """One step of the actor: SAC's term, plus the BC term on the demonstration rows where ``bc_weight`` > 0
        and the anchor term on every row where ``anchor_weight`` > 0 (``gaps``: the step's action gap to the
        source, where one is attached)."""
        q_pi = th.cat(self.critic(data.observations, actions_pi), dim=1)
        min_q_pi, _ = th.min(q_pi, dim=1, keepdim=True)
        sac_term = ent_coef * log_prob - min_q_pi
        bc = self.bc_weight > 0 and n_demo > 0
        anchor = self._anchor_term(data, gaps)
        if bc or self.anchor_weight > 0:
            # >= 1: a young critic's Q is ~0, and dividing by it would let its noise swamp the cloning term
            sac_term = sac_term / min_q_pi.abs().mean().detach().clamp_min(1.0)
        actor_loss = sac_term.mean()
        if bc:
            actor_loss = actor_loss + self.bc_weight * self._bc_term(data, n_demo, logs)
        if self.anchor_weight > 0:
            logs["anchor_loss"].append(anchor.item())
            actor_loss = actor_loss + self.anchor_weight * anchor
        self.actor.optimizer.zero_grad()
        actor_loss.backward()
        self.actor.optimizer.step()
        return actor_loss.item()

    def _anchor_term(self, data: DictReplayBufferSamples, gaps: list[float]) -> th.Tensor | None:
        """The batch's mean squared gap between the actor's and the source actor's deterministic actions (with
        a gradient where ``anchor_weight`` > 0); None without a source. Appends its value to ``gaps``."""
        if self.source_actor is None:
            return None
        with th.no_grad():
            source_mean, _, _ = self.source_actor.get_action_dist_params(data.observations)
            target = th.tanh(source_mean)
        with th.set_grad_enabled(self.anchor_weight > 0):
            mean, _, _ = self.actor.get_action_dist_params(data.observations)
            gap = ((th.tanh(mean) - target) ** 2).sum(dim=1).mean()
        gaps.append(gap.item())
        return gap

    def _bc_term(self, data: DictReplayBufferSamples, n_demo: int, logs: dict[str, list[float]]) -> th.Tensor:
        """The cloning loss on the batch's first ``n_demo`` rows (the demonstrations') and on labelled states in
        proportion (``attach_labels``), a mean over them, Q-filtered unless ``q_filter`` is off (``q_filter_accept``
        is then the share the filter would have kept)."""
        obs = {k: v[:n_demo] for k, v in data.observations.items()}
        obs, demo_actions = self._with_labels(obs, data.actions[:n_demo], self._label_rows(n_demo, of_total=False))
        mean, log_std, _ = self.actor.get_action_dist_params(obs)
        pi_actions = th.tanh(mean)  # the deterministic action (SB3's squashed Gaussian's mode)
        with th.no_grad():
            q_demo = th.min(th.cat(self.critic(obs, demo_actions), dim=1), dim=1).values
            q_pi = th.min(th.cat(self.critic(obs, pi_actions.detach()), dim=1), dim=1).values
            preferred = (q_demo > q_pi).float()
            accept = preferred if self.q_filter else th.ones_like(q_demo)
        logs["q_filter_accept"].append(preferred.mean().item())  # what the filter keeps (or would, with it off)
        logs["q_demo"].append(q_demo.mean().item())
        logs["q_pi_demo"].append(q_pi.mean().item())
        loss = (accept * self._bc_error(mean, log_std, demo_actions, logs)).mean()
        logs["bc_loss"].append(loss.item())
        return loss
