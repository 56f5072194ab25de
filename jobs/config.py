"""One validated config per training run, and presets as data files (``presets/<name>.toml``).

Everything that reaches SB3 is a typed field here: a preset file or an override with an unknown key, a
wrong type or a value out of range is a ``ValueError`` (pydantic's ``ValidationError``) naming the field,
the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import json
import tomllib
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from envs import EnvConfig
from envs.config import (
    CLEARANCE_MM_MAX, DISTURBANCE_N_MAX, INITIAL_OFFSET_MAX, PEG_OFFSET_MM_MAX, PRESS_PENALTY_MAX, ActionSpace,
    CartesianOrientation, JointTarget,
)
from jobs.seeds import SEED_STRIDE
from jobs.vocabulary import PRESET_NAMES, Curriculum, InitModel, PresetName

PRESET_DIR = Path(__file__).with_name("presets")

PositiveInt = Annotated[int, Field(ge=1)]
DEMO_BATCH_SHARE_MAX = 0.9  # at least a tenth of every batch stays the policy's own experience
DEMO_EPISODES_MAX = SEED_STRIDE  # demonstrations and DAgger episodes share a run's block of demonstration starts
DAGGER_ROUNDS_MAX = 20


class _Strict(BaseModel):
    # strict: a value of another type is an error, never converted (True is not 1, "2" is not 2.0), which is
    # also what the OpenAPI document says of these fields
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class SacSettings(_Strict):
    """SAC and HER hyperparameters (SB3 names; units noted where they are not obvious)."""

    learning_rate: float = Field(gt=0.0, le=1.0)
    learning_rate_final: float | None = Field(
        default=None, gt=0.0, le=1.0,
        description="anneal the learning rate linearly from learning_rate to this over the run's env-step budget "
                    "(None: constant, SB3's default)",
    )
    learning_rate_final_at: float | None = Field(
        default=None, gt=0.0, le=1.0,
        description="instead of the anneal: the rate stays learning_rate until an evaluation's physical success "
                    "reaches this, then is learning_rate_final for the rest of the run (needs learning_rate_final)",
    )
    batch_size: int = Field(ge=1, le=65536)
    buffer_size: int = Field(ge=100, le=10_000_000, description="transitions")
    learning_starts: int = Field(ge=1, description="env steps before the first gradient step")
    tau: float = Field(gt=0.0, le=1.0)
    gamma: float = Field(gt=0.0, lt=1.0)
    train_freq: PositiveInt = Field(description="collect this many steps or episodes between training phases")
    train_freq_unit: Literal["step", "episode"]
    gradient_steps: PositiveInt = Field(description="gradient steps per training phase")
    ent_coef: float | Literal["auto"] = "auto"
    net_arch_pi: list[Annotated[int, Field(ge=1, le=4096)]] = Field(min_length=1, max_length=8, description="hidden layer sizes")
    net_arch_qf: list[Annotated[int, Field(ge=1, le=4096)]] = Field(min_length=1, max_length=8, description="hidden layer sizes")
    n_sampled_goal: int = Field(ge=1, le=16)
    goal_selection_strategy: Literal["future", "final", "episode"] = "future"

    @field_validator("learning_rate_final_at")
    @classmethod
    def _switch_needs_final(cls, v, info):
        # (absent from info.data: learning_rate_final itself was invalid, and says so)
        if v is not None and "learning_rate_final" in info.data and info.data["learning_rate_final"] is None:
            raise ValueError(f"learning_rate_final_at={v} needs learning_rate_final (the rate it switches to; got None)")
        return v

    @field_validator("ent_coef")
    @classmethod
    def _positive_ent_coef(cls, v):
        if isinstance(v, float) and v <= 0:
            raise ValueError(f"must be 'auto' or a number > 0 (got {v})")
        return v


class EnvSettings(_Strict):
    max_episode_steps: int = Field(ge=1, le=400, description="policy steps per episode (the paper: 400)")
    terminate_on_success: bool


class EvalSettings(_Strict):
    every_epochs: PositiveInt
    episodes: PositiveInt


class Budget(_Strict):
    total_timesteps: PositiveInt | None = None
    epochs: PositiveInt | None = None

    @model_validator(mode="after")
    def _exactly_one(self):
        if (self.total_timesteps is None) == (self.epochs is None):
            raise ValueError("give exactly one of total_timesteps or epochs")
        return self


def lay_over(base: dict[str, Any], options: dict[str, Any]) -> dict[str, Any]:
    """Run options laid over others (a preset's ``[[run_for]]`` over its ``[run]``, a run's over its preset's, a
    study's ``[[run_for]]`` over a grid point): each replaces, but ``overrides`` merge key by key (a table that
    anneals the learning rate keeps the other overrides). Returns a new dict."""
    out = dict(base)
    for key, value in options.items():
        merge = key == "overrides" and isinstance(value, dict) and isinstance(out.get(key), dict)
        out[key] = {**out[key], **value} if merge else value
    return out


# What names a run itself: the options a preset's ``[run]`` / ``[[run_for]]`` may not give, never a "changed" option,
# and a training job row's filter columns (storage.job_rows.add_job's labels).
RUN_IDENTITY = ("action_space", "clearance_mm", "seed", "preset")


class PresetRunFor(_Strict):
    """Run options a preset gives the runs of some action spaces (``[[run_for]]``), over its ``[run]``."""

    only: dict[Literal["action_space"], list[ActionSpace]] = Field(min_length=1, description='e.g. action_space = ["joint_position"]')
    set: dict[str, Any] = Field(min_length=1, description="training-config fields those runs get by default")


class Preset(_Strict):
    name: str
    description: str
    env: EnvSettings
    sac: SacSettings
    eval: EvalSettings
    budget: Budget
    checkpoint_every_epochs: PositiveInt
    # Run options this preset gives a run that does not set them itself (a recipe: docs/TRAINING.md "Presets").
    run: dict[str, Any] = Field(default_factory=dict, description="run options every run of this preset gets by default")
    run_for: list[PresetRunFor] = Field(default_factory=list, max_length=16,
                                        description="run options by action space, over run (a later one wins a key)")

    @model_validator(mode="after")
    def _consistent(self):
        _check_learning_starts(self.sac.learning_starts, self.env.max_episode_steps)
        for where, options in [("run", self.run), *((f"run_for[{i}].set", c.set) for i, c in enumerate(self.run_for))]:
            for key in options:
                if key in RUN_IDENTITY or key not in TrainConfig.model_fields:
                    allowed = sorted(set(TrainConfig.model_fields) - set(RUN_IDENTITY))
                    raise ValueError(f"{where}: {key!r} is not a run option a preset can give (allowed: {allowed})")
        return self

    def run_options(self, action_space: Any) -> dict[str, Any]:
        """The run options this preset gives a run of ``action_space`` (``overrides`` merged key by key)."""
        out = dict(self.run)
        for case in self.run_for:
            if action_space in case.only["action_space"]:
                out = lay_over(out, case.set)
        return out

    def settings(self) -> dict[str, Any]:
        """What the preset sets of the run's training (env, SAC, evaluation, budget, checkpoints), as JSON:
        its run options are the run's own and are shown with them."""
        return self.model_dump(mode="json", exclude={"run", "run_for"})


def _check_learning_starts(learning_starts: int, max_episode_steps: int) -> None:
    # SB3's HerReplayBuffer samples only finished episodes: before the first one ends it has nothing.
    if learning_starts <= max_episode_steps:
        raise ValueError(
            f"learning_starts must be > max_episode_steps ({max_episode_steps}) (got {learning_starts}): "
            "HER can sample only finished episodes"
        )


class SacOverrides(_Strict):
    """Optional per-run changes to the preset's SAC/HER settings; same fields and rules as ``SacSettings``."""

    learning_rate: float | None = None
    learning_rate_final: float | None = None
    learning_rate_final_at: float | None = None
    batch_size: int | None = None
    buffer_size: int | None = None
    learning_starts: int | None = None
    tau: float | None = None
    gamma: float | None = None
    train_freq: int | None = None
    train_freq_unit: Literal["step", "episode"] | None = None
    gradient_steps: int | None = None
    ent_coef: float | Literal["auto"] | None = None
    net_arch_pi: list[int] | None = None
    net_arch_qf: list[int] | None = None
    n_sampled_goal: int | None = None
    goal_selection_strategy: Literal["future", "final", "episode"] | None = None
    max_episode_steps: int | None = Field(default=None, ge=1, le=400)
    eval_every_epochs: int | None = Field(default=None, ge=1)
    eval_episodes: int | None = Field(default=None, ge=1)
    checkpoint_every_epochs: int | None = Field(default=None, ge=1)

    def set_fields(self) -> dict:
        return self.model_dump(exclude_none=True)


class TrainConfig(_Strict):
    """A training run: what the CLI takes, the worker queues and the API echoes."""

    action_space: ActionSpace = Field(description="the single-arm controllers the policy commands (docs/ENVIRONMENT.md)")
    clearance_mm: float = Field(gt=0.0, le=CLEARANCE_MM_MAX, description="hole minus peg diameter, mm")
    seed: int = Field(ge=0, le=2**31 - 1, description="the run's seed: its networks, training starts and demonstrations")
    preset: PresetName = Field(default="fast", description="the training preset, jobs/presets/<name>.toml")
    total_timesteps: int | None = Field(default=None, ge=1, le=1_000_000_000, description="env steps (default: the preset's budget)")
    epochs: int | None = Field(default=None, ge=1, le=10_000_000, description="training episodes (default: the preset's budget)")
    initial_offset: float = Field(default=0.10, ge=0.0, le=INITIAL_OFFSET_MAX, description="start-pose noise, fraction of each joint's value")
    disturbance_n: float = Field(default=0.0, ge=0.0, le=DISTURBANCE_N_MAX, description="training-time disturbance force, N")
    peg_offset_mm: float = Field(default=0.0, ge=0.0, le=PEG_OFFSET_MM_MAX, description="training-time peg offset, mm")
    cartesian_orientation: CartesianOrientation = Field(
        default="action", description="Cartesian spaces: the policy commands orientation too (action, the paper) or the "
                                      "controller holds the approach axis (fixed: easier; not the paper)",
    )
    joint_target: JointTarget = Field(
        default="absolute", description="joint_position: the action is q_desired (absolute, the paper) or a change of q (delta)"
    )
    demonstrations: int = Field(
        default=0, ge=0, le=DEMO_EPISODES_MAX,
        description="oracle episodes put into the replay buffer before training (DDPGfD-style; 0: none, the plain recipe)",
    )
    curriculum: Curriculum = Field(
        default="none",
        description="start_spread: train from a narrow start spread, widened to initial_offset as training succeeds (evaluation: the full spread)",
    )
    # The demonstration recipe (worker.training.demo_sac; docs/TRAINING.md "Demonstrations"). Each off by default.
    demo_batch_share: float = Field(
        default=0.0, ge=0.0, le=DEMO_BATCH_SHARE_MAX,
        description="fraction of every gradient batch drawn from the demonstrations' own HER buffer (0: they share the policy's buffer; needs demonstrations)",
    )
    bc_weight: float = Field(
        default=0.0, ge=0.0, le=1000.0,
        description="weight of the behaviour-cloning term on demonstration samples, Q-filtered (0: none; needs demo_batch_share)",
    )
    q_filter: bool = Field(
        default=True, description="clone a demonstrated action only where the critic rates it above the policy's (Nair et al. 2018)",
    )
    bc_on_samples: bool = Field(
        default=False,
        description="clone the actor's sampled action, not its mean, so that the cloning also narrows its exploration "
                    "noise on demonstration states (needs bc_weight or bc_pretrain_steps)",
    )
    bc_pretrain_steps: int = Field(
        default=0, ge=0, le=200_000,
        description="gradient steps of behaviour cloning on the demonstrations before the first online step (0: none; needs demo_batch_share)",
    )
    dagger_rounds: int = Field(
        default=0, ge=0, le=DAGGER_ROUNDS_MAX,
        description="rounds of DAgger after the BC pretraining: the cloned policy runs dagger_episodes episodes, the "
                    "oracle labels every state it visits, the clone is refitted on demonstrations and labels "
                    "(bc_pretrain_steps), and the labels stay in the cloning term (0: none; needs bc_pretrain_steps)",
    )
    dagger_episodes: int = Field(
        default=25, ge=1, le=DEMO_EPISODES_MAX, description="the cloned policy's episodes per DAgger round",
    )
    demo_starts: float = Field(
        default=0.0, ge=0.0, le=1.0,
        description="fraction of training episodes started from a demonstration's state k steps before it inserted (reverse curriculum; needs demonstrations)",
    )
    critic_layer_norm: bool = Field(default=False, description="LayerNorm after every hidden layer of the critics (RLPD)")
    normalize_observations: bool = Field(
        default=False, description="running per-feature standardisation of observations and goals, inside the policy",
    )
    joint_residual: bool = Field(
        default=False,
        description="joint_position with absolute targets: the actor's mean is the target that holds the current "
                    "configuration plus a learned change at the delta form's scale (0.05 rad per unit); the action stays "
                    "q_desired. Ignored by the Cartesian spaces (as joint_target is)",
    )
    physical_reward: bool = Field(
        default=False,
        description="the reward counts an insertion only while the step's deepest contact stays under half the clearance "
                    "(the physical success's bound), HER's relabelled rewards too; off: the paper's pose-only reward",
    )
    terminate_on_press: bool = Field(
        default=False,
        description="needs physical_reward: a training episode ends at its first inserted step whose deepest contact "
                    "reaches the physical bound (the step that makes the evaluation's physical success impossible), "
                    "so that a press earns nothing after it either; evaluations and demonstrations run to the end",
    )
    press_penalty: float = Field(
        default=0.0, ge=0.0, le=PRESS_PENALTY_MAX,
        description="needs physical_reward: the reward of an inserted step whose deepest contact reached the physical "
                    "bound is -press_penalty instead of 0 (HER's relabelled rewards too), so that a press costs more "
                    "than the one step it did not earn; 0: none",
    )
    clearance_mm_start: float | None = Field(
        default=None, gt=0.0, le=CLEARANCE_MM_MAX,
        description="a clearance curriculum: train in this wider hole until an evaluation (at clearance_mm, as always) "
                    "inserts in clearance_switch_at of its episodes, then at clearance_mm (None: clearance_mm throughout)",
    )
    clearance_switch_at: float = Field(
        default=0.9, gt=0.0, le=1.0,
        description="the evaluation's inserted share (at clearance_mm) at which a clearance curriculum moves its "
                    "training to clearance_mm (needs clearance_mm_start)",
    )
    init_from_run: int | None = Field(
        default=None, ge=1,
        description="a fine-tune: the networks, input statistics and entropy coefficient start from this training run's "
                    "model (init_from_model), of the same action space and policy structure; the buffers start empty, "
                    "the demonstrations are made anew (None: from scratch)",
    )
    init_from_model: InitModel = Field(
        default="best", description="which model of init_from_run a fine-tune starts from (needs init_from_run)",
    )
    init_optimizers: bool = Field(
        default=False,
        description="a fine-tune's optimisers (the actor's, the critics' and the entropy coefficient's Adam) start "
                    "from the source model's state instead of anew (needs init_from_run)",
    )
    actor_freeze_steps: int = Field(
        default=0, ge=0, le=1_000_000,
        description="a fine-tune's first gradient steps update only the critics (and their targets): the actor and the "
                    "entropy coefficient stay the source's until the critics have learned the new setting's values "
                    "(needs init_from_run and the demonstration-aware SAC)",
    )
    anchor_weight: float = Field(
        default=0.0, ge=0.0, le=1000.0,
        description="a fine-tune's actor loss gains anchor_weight times the squared gap between its actions and its "
                    "source policy's (a frozen copy), SAC's term divided by the batch's mean |Q| as with bc_weight "
                    "(needs init_from_run and the demonstration-aware SAC; 0: no anchor)",
    )
    overrides: SacOverrides = SacOverrides()
    _env: EnvConfig = PrivateAttr()  # built once, by the validation that checks it

    @model_validator(mode="before")
    @classmethod
    def _preset_run_options(cls, data: Any) -> Any:
        """The preset's run options (``[run]``, ``[[run_for]]``) for every option the run does not give itself;
        its overrides merge key by key under the run's (an override the run gives wins, ``None`` gives none)."""
        if not isinstance(data, dict):
            return data
        name = data.get("preset", cls.model_fields["preset"].default)
        if name not in PRESET_NAMES:
            return data  # the field's own error says what is allowed
        options = load_preset(name).run_options(data.get("action_space"))
        if not options:
            return data
        if any(data.get(k) is not None for k in ("total_timesteps", "epochs")):
            options = {k: v for k, v in options.items() if k not in ("total_timesteps", "epochs")}  # the run's budget
        given = data.get("overrides")
        if isinstance(given, SacOverrides):
            given = given.set_fields()
        if isinstance(given, dict) and isinstance(options.get("overrides"), dict):  # anything else: the field's own error
            data = {**data, "overrides": {k: v for k, v in given.items() if v is not None}}
        return lay_over(options, data)

    @model_validator(mode="after")
    def _validate(self):
        if self.total_timesteps is not None and self.epochs is not None:
            raise ValueError("give at most one of total_timesteps or epochs (the preset's budget applies otherwise)")
        try:
            preset = self.resolved_preset()  # the overrides must make a valid preset
        except ValidationError as exc:
            raise _at_overrides(exc, self.overrides.set_fields()) from None
        # The env's own rules and messages (clearance range, offsets, forces), from the fields both models declare.
        self._env = EnvConfig(**{name: getattr(self, name) for name in RUN_ENV_FIELDS},
                              terminate_on_success=preset.env.terminate_on_success)
        self._check_clearance_curriculum()
        if self.terminate_on_press and not self.physical_reward:
            raise ValueError("terminate_on_press=True needs physical_reward=True (the press's step must earn nothing: "
                             "with the pose-only reward it would end the episode paid as a success; got False)")
        if self.init_from_run is None and self.init_from_model != type(self).model_fields["init_from_model"].default:
            raise ValueError(f"init_from_model={self.init_from_model!r} needs init_from_run (the run whose model "
                             "a fine-tune starts from; got None)")
        if self.init_optimizers and self.init_from_run is None:
            raise ValueError("init_optimizers=True needs init_from_run (the run whose model, and its optimisers' "
                             "state, a fine-tune starts from; got None)")
        if self.actor_freeze_steps and self.init_from_run is None:
            raise ValueError(f"actor_freeze_steps={self.actor_freeze_steps} needs init_from_run (a fine-tune: a run from "
                             "scratch has no actor worth keeping; got None)")
        if self.actor_freeze_steps and not self.uses_demo_sac():
            raise ValueError(f"actor_freeze_steps={self.actor_freeze_steps} needs the demonstration-aware SAC (an option "
                             "of the demonstration recipe on, e.g. the recipe preset's; plain SB3 SAC has no such step)")
        if self.anchor_weight and self.init_from_run is None:
            raise ValueError(f"anchor_weight={self.anchor_weight:g} needs init_from_run (the source policy the anchor "
                             "holds the actor near; got None)")
        if self.anchor_weight and not self.uses_demo_sac():
            raise ValueError(f"anchor_weight={self.anchor_weight:g} needs the demonstration-aware SAC (an option of the "
                             "demonstration recipe on, e.g. the recipe preset's; plain SB3 SAC has no such term)")
        try:
            self._check_demo_options(preset)
        except ValueError as exc:
            given = load_preset(self.preset).run_options(self.action_space)
            if not given:
                raise
            raise ValueError(f"{exc} (the {self.preset} preset gives a {self.action_space} run "
                             f"{', '.join(f'{k}={v}' for k, v in given.items())} unless it sets them itself)") from None
        return self

    def env_config(self) -> EnvConfig:
        """The run's env: its own options and the preset's episode rule (built by the validation)."""
        return self._env

    def model_copy(self, *, update: dict[str, Any] | None = None, deep: bool = False):
        """A copy; with ``update``, validated again: pydantic's copy does not validate, so the changed fields
        would pass unchecked and the env config built by the validation would be the old one."""
        if update:
            return type(self).model_validate({**self.model_dump(), **update})
        return super().model_copy(deep=deep)

    def policy_structure(self, preset: Preset | None = None) -> dict[str, Any]:
        """What shapes the run's policy and critics (a fine-tune's source must have the same, ``init_from_run``);
        the worker builds the networks from it. ``preset``: the run's resolved preset, where the caller has it."""
        sac = (preset or self.resolved_preset()).sac
        return {"action_space": self.action_space, "net_arch_pi": list(sac.net_arch_pi),
                "net_arch_qf": list(sac.net_arch_qf), "critic_layer_norm": self.critic_layer_norm,
                "normalize_observations": self.normalize_observations, "joint_residual": self.applies_joint_residual(),
                "demonstration-aware SAC": self.uses_demo_sac()}

    def applies_joint_residual(self) -> bool:
        return self.joint_residual and self.action_space == "joint_position"

    def uses_demo_sac(self) -> bool:
        """Whether the run needs the demonstration-aware SAC (any recipe option on) rather than plain SB3 SAC."""
        return bool(self.demo_batch_share or self.bc_weight or self.bc_pretrain_steps or self.dagger_rounds or self.demo_starts
                    or self.critic_layer_norm or self.normalize_observations or self.applies_joint_residual())

    def _check_clearance_curriculum(self) -> None:
        if self.clearance_mm_start is not None and self.clearance_mm_start <= self.clearance_mm:
            raise ValueError(f"clearance_mm_start={self.clearance_mm_start:g} must be wider than clearance_mm="
                             f"{self.clearance_mm:g} (a clearance curriculum starts in the easier hole)")
        default_switch = type(self).model_fields["clearance_switch_at"].default
        if self.clearance_mm_start is None and self.clearance_switch_at != default_switch:
            raise ValueError(f"clearance_switch_at={self.clearance_switch_at:g} needs clearance_mm_start (the wider "
                             "hole it switches from; got None)")

    def _check_demo_options(self, preset: Preset) -> None:
        if self.joint_residual and self.action_space == "joint_position" and self.joint_target != "absolute":
            raise ValueError(f"joint_residual=True needs joint_target 'absolute' (got {self.joint_target!r})")
        for name in ("demo_batch_share", "bc_weight", "bc_pretrain_steps", "demo_starts"):
            value = getattr(self, name)
            if value and not self.demonstrations:
                raise ValueError(f"{name}={value} needs demonstrations > 0 (got demonstrations=0)")
        for name in ("bc_weight", "bc_pretrain_steps"):  # both read the demonstrations' own buffer
            value = getattr(self, name)
            if value and not self.demo_batch_share:
                raise ValueError(f"{name}={value} needs demo_batch_share > 0 (the demonstrations' own buffer; got 0)")
        if self.dagger_rounds and not self.bc_pretrain_steps:
            raise ValueError(f"dagger_rounds={self.dagger_rounds} needs bc_pretrain_steps > 0 (each round refits the clone; got 0)")
        oracle_episodes = self.demonstrations + self.dagger_rounds * self.dagger_episodes
        if self.dagger_rounds and oracle_episodes > DEMO_EPISODES_MAX:
            raise ValueError(
                f"demonstrations={self.demonstrations} and dagger_rounds={self.dagger_rounds} x dagger_episodes="
                f"{self.dagger_episodes} are {oracle_episodes} episodes from the run's demonstration starts: at most "
                f"{DEMO_EPISODES_MAX}")
        if self.bc_on_samples and not (self.bc_weight or self.bc_pretrain_steps):
            raise ValueError("bc_on_samples=True needs bc_weight > 0 or bc_pretrain_steps > 0 (it changes the cloning term; got neither)")
        if self.demonstrations:
            # The oracle's episodes must fit the buffer they go into with room to spare.
            demo_steps = self.demonstrations * preset.env.max_episode_steps
            capacity = preset.sac.buffer_size
            if demo_steps > capacity:
                raise ValueError(
                    f"demonstrations={self.demonstrations} of up to {preset.env.max_episode_steps} steps "
                    f"({demo_steps} transitions) do not fit the replay buffer of {capacity}: at most "
                    f"{capacity // preset.env.max_episode_steps}"
                )

    def resolved_preset(self) -> Preset:
        """The preset with this run's budget and overrides applied, validated as a whole; computed once per
        distinct (preset, overrides, budget) in a process (a ``Preset`` is frozen, so one object serves all)."""
        overrides = json.dumps(self.overrides.set_fields(), sort_keys=True)
        return _resolve_preset(self.preset, overrides, self.total_timesteps, self.epochs)

    def env_options(self) -> dict:
        """``gym.make``'s keyword arguments for the run's env (``env_config()`` as a dict, the scene's options)."""
        return {name: getattr(self._env, name) for name in (*RUN_ENV_FIELDS, "terminate_on_success")}


# The run options that are the env's own: EnvConfig's fields that TrainConfig declares too (by name; the rest of
# EnvConfig, controller_profile and record, belong to evaluations and recordings, terminate_on_success to the preset).
RUN_ENV_FIELDS = tuple(f.name for f in dataclasses.fields(EnvConfig) if f.name in TrainConfig.model_fields)


# Where an override lands in the preset (``_resolve_preset``); every other override is a ``sac`` setting.
_OVERRIDE_PLACES = {"max_episode_steps": ("env", "max_episode_steps"), "eval_every_epochs": ("eval", "every_epochs"),
                    "eval_episodes": ("eval", "episodes"), "checkpoint_every_epochs": ("checkpoint_every_epochs",)}


def _at_overrides(exc: ValidationError, given: dict) -> ValidationError:
    """The preset's errors located at the overrides that caused them (``sac.batch_size`` -> ``overrides.batch_size``):
    the field the user gave, not the preset's section it lands in."""
    where = {_OVERRIDE_PLACES.get(key, ("sac", key)): key for key in given}
    # The one rule across sections (learning_starts > max_episode_steps): at whichever of the two was given.
    where[()] = next((key for key in ("learning_starts", "max_episode_steps") if key in given), None)
    errors = []
    for e in exc.errors(include_url=False):
        key = where.get(tuple(e["loc"]))
        errors.append({"type": e["type"], "loc": ("overrides", key) if key else e["loc"],
                       "input": given[key] if key else e["input"], **({"ctx": e["ctx"]} if "ctx" in e else {})})
    return ValidationError.from_exception_data(exc.title, errors)


@lru_cache(maxsize=1024)
def _resolve_preset(name: str, overrides_json: str, total_timesteps: int | None, epochs: int | None) -> Preset:
    """``TrainConfig.resolved_preset``'s work, keyed by what it depends on (the overrides as sorted JSON)."""
    base = load_preset(name)
    data = base.model_dump()
    ov = json.loads(overrides_json)
    env_keys = {"max_episode_steps"}
    for key, value in ov.items():
        if key in env_keys:
            data["env"][key] = value
        elif key == "eval_every_epochs":
            data["eval"]["every_epochs"] = value
        elif key == "eval_episodes":
            data["eval"]["episodes"] = value
        elif key == "checkpoint_every_epochs":
            data["checkpoint_every_epochs"] = value
        else:
            data["sac"][key] = value
    if total_timesteps is not None:
        data["budget"] = {"total_timesteps": total_timesteps}
    elif epochs is not None:
        data["budget"] = {"epochs": epochs}
    return Preset.model_validate(data)


@lru_cache(maxsize=None)
def load_preset(name: str) -> Preset:
    """Load and validate ``presets/<name>.toml``; unknown keys are errors."""
    if name not in PRESET_NAMES:
        raise ValueError(f"preset must be one of {list(PRESET_NAMES)} (got {name!r})")
    return load_preset_file(PRESET_DIR / f"{name}.toml")


def load_preset_file(path: Path) -> Preset:
    data = _preset_data(path)
    try:
        return Preset.model_validate({"name": path.stem, **data})
    except ValueError as exc:
        raise ValueError(f"invalid preset file {path}: {exc}") from exc


def _preset_data(path: Path, seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A preset file's data; ``base = "<name>"`` starts from that preset's (its env, sac and eval tables merged
    key by key, every other value replaced)."""
    if path in seen:
        raise ValueError(f"invalid preset file {path}: its bases form a cycle ({' -> '.join(p.stem for p in (*seen, path))})")
    with open(path, "rb") as f:
        data = tomllib.load(f)
    base = data.pop("base", None)
    if base is None:
        return data
    if base not in PRESET_NAMES:
        raise ValueError(f"invalid preset file {path}: base must be one of {list(PRESET_NAMES)} (got {base!r})")
    out = _preset_data(PRESET_DIR / f"{base}.toml", (*seen, path))
    for key in ("run", "run_for"):  # a base's run options are not inherited: a preset says its own
        out.pop(key, None)
    for key, value in data.items():
        out[key] = {**out[key], **value} if key in ("env", "sac", "eval") and key in out else value
    return out


# The options that make a run another experiment than its action space, clearance, preset and seed say, and
# how its name shows them when they are not their defaults.
_NAME_MARKS = {
    "cartesian_orientation": lambda v: f"ori-{v}",
    "joint_target": lambda v: f"{v}-targets",
    "initial_offset": lambda v: f"spread{v:g}",
    "disturbance_n": lambda v: f"push{v:g}N",
    "peg_offset_mm": lambda v: f"pegoff{v:g}mm",
    "demonstrations": lambda v: f"demos{v}",
    "curriculum": lambda v: f"curr-{v}",
    "demo_batch_share": lambda v: f"share{v:g}",
    "bc_weight": lambda v: f"bc{v:g}",
    "bc_on_samples": lambda v: "bcsample",
    "bc_pretrain_steps": lambda v: f"pre{v}",
    "dagger_rounds": lambda v: f"dagger{v}",
    "dagger_episodes": lambda v: f"x{v}",
    "demo_starts": lambda v: f"dstarts{v:g}",
    "critic_layer_norm": lambda v: "ln",
    "normalize_observations": lambda v: "norm",
    "joint_residual": lambda v: "residual",
    "q_filter": lambda v: "noqfilter",
    "physical_reward": lambda v: "physrew",
    "terminate_on_press": lambda v: "endpress",
    "press_penalty": lambda v: f"presspen{v:g}",
    "clearance_mm_start": lambda v: f"from{v:g}mm",
    "clearance_switch_at": lambda v: f"at{v:g}",
    "init_from_run": lambda v: f"init{v}",
    "init_from_model": lambda v: v,
    "init_optimizers": lambda v: "initopt",
    "actor_freeze_steps": lambda v: f"freeze{v}",
    "anchor_weight": lambda v: f"anchor{v:g}",
}


def run_name(job) -> str:
    """A run's display name from its config (``job.config``, or the config dict itself), e.g.
    ``cartesian_impedance-2mm-fast-seed0``; each option away from its default adds a mark, so that runs that
    differ only there are told apart: ``joint_position-2mm-fast-seed0-demos10``, ``...-ori-fixed``.
    ``joint_target`` and ``joint_residual`` mark only joint-position runs (the others ignore it); ``overrides`` adds
    ``-ov`` and each one given, ``-ov-learning_rate_final0.0001-net_arch_pi128x128``."""
    c = job if isinstance(job, dict) else job.config
    name = f"{c.get('action_space')}-{c.get('clearance_mm'):g}mm-{c.get('preset')}-seed{c.get('seed')}"
    fields = TrainConfig.model_fields
    for key, mark in _NAME_MARKS.items():
        if key in ("joint_target", "joint_residual") and c.get("action_space") != "joint_position":
            continue
        if key == "dagger_episodes" and not c.get("dagger_rounds"):
            continue
        if key == "clearance_switch_at" and c.get("clearance_mm_start") is None:
            continue
        if key == "init_from_model" and c.get("init_from_run") is None:
            continue
        if key in c and c[key] != fields[key].default:
            name += "-" + mark(c[key])
    given = c.get("overrides") or {}
    changed = [(k, given[k]) for k in SacOverrides.model_fields if given.get(k) is not None]  # declared order
    if changed:
        name += "-ov" + "".join(f"-{k}{_name_value(v)}" for k, v in changed)
    return name


def _name_value(value) -> str:
    """An override's value in a run's name (which is also its folder's: no spaces, no slashes)."""
    if isinstance(value, (list, tuple)):
        return "x".join(map(_name_value, value))
    if isinstance(value, float):
        return f"{value:g}"
    return str(value).replace("/", "_").replace(" ", "_")
