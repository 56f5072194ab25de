"""Each record is declared once and the rest derived from it: a training config's fields (``jobs.config.TrainConfig``)
arrive in the command line's options, the API's schemas, the sweep grid's keys, ``/api/meta``'s defaults and the
UI's run form; an evaluation episode's fields (``jobs.evaluation.EpisodeResult``) are the stored columns, the API's
episode schema and the run page's episode table. A field added to the model and forgotten in one of them fails here."""

import argparse
import re
from pathlib import Path

from pydantic import Field

from app.routes.service import run_defaults
from app.schemas import RunCreate
from dualarm.run_args import add_run_config_args, run_config_from_args
from jobs.config import TrainConfig
from jobs.evaluation import EpisodeResult
from jobs.vocabulary import GRID_KEYS

ROOT = Path(__file__).resolve().parent.parent
FIELDS = set(TrainConfig.model_fields)


class Extended(TrainConfig):
    """A copy of the model with one new option, as a maintainer would add it."""

    tuning_knob: float = Field(default=0.5, ge=0.0, description="a new option")
    fancy_switch: bool = Field(default=False, description="a new switch")


def _parse(model, argv):
    parser = argparse.ArgumentParser()
    add_run_config_args(parser, model)
    return run_config_from_args(parser.parse_args(argv), model), parser


def test_a_new_field_arrives_in_the_command_line_without_another_edit():
    required = ["--action-space", "joint_position", "--clearance-mm", "2", "--seed", "1"]
    config, parser = _parse(Extended, required + ["--tuning-knob", "0.7", "--fancy-switch"])
    assert config["tuning_knob"] == 0.7 and config["fancy_switch"] is True
    assert "a new option (default 0.5, or the preset's)" in parser.format_help()
    assert "--fancy-switch, --no-fancy-switch" in parser.format_help()
    config, _ = _parse(Extended, required)
    assert "tuning_knob" not in config and "fancy_switch" not in config  # not given: the preset's, else the default
    made = Extended(**config)  # what the options give is a valid config of the model
    assert made.tuning_knob == 0.5 and made.fancy_switch is False


def test_options_not_given_leave_the_presets_run_options_and_those_given_win():
    required = ["--action-space", "cartesian_impedance", "--clearance-mm", "2", "--seed", "1", "--preset", "recipe"]
    recipe = TrainConfig(**_parse(TrainConfig, required)[0])
    assert (recipe.demonstrations, recipe.bc_weight, recipe.critic_layer_norm, recipe.q_filter, recipe.total_timesteps) == (100, 20.0, True, False, 60_000)
    mine = TrainConfig(**_parse(TrainConfig, required + ["--no-critic-layer-norm", "--q-filter", "--bc-weight", "5",
                                                         "--epochs", "20", "--set", "gamma=0.95"])[0])
    assert (mine.demonstrations, mine.bc_weight, mine.critic_layer_norm, mine.q_filter) == (100, 5.0, False, True)
    assert (mine.total_timesteps, mine.epochs, mine.overrides.gamma, mine.overrides.learning_rate_final) == (None, 20, 0.95, 1e-4)


def test_every_field_is_an_option_and_each_value_comes_through():
    # a value away from its default for each field; the argv is written from the model, not by hand
    changed = {"action_space": "variable_impedance", "clearance_mm": 0.5, "seed": 7, "preset": "demos",
               "total_timesteps": 1234, "initial_offset": 0.05, "disturbance_n": 2.0, "peg_offset_mm": 0.5,
               "cartesian_orientation": "fixed", "joint_target": "delta", "demonstrations": 3, "curriculum": "start_spread",
               "demo_batch_share": 0.3, "bc_weight": 2.0, "q_filter": False, "bc_on_samples": True, "bc_pretrain_steps": 5,
               "dagger_rounds": 2, "dagger_episodes": 4, "demo_starts": 0.1,
               "critic_layer_norm": True, "normalize_observations": True, "joint_residual": True,
               "physical_reward": True, "terminate_on_press": True, "press_penalty": 2.0, "clearance_mm_start": 2.0, "clearance_switch_at": 0.8,
               "init_from_run": 3, "init_from_model": "final", "init_optimizers": True,
               "actor_freeze_steps": 5, "anchor_weight": 2.0}
    assert set(changed) == FIELDS - {"overrides", "epochs"}, "give the new field a value here"
    argv = []
    for name, value in changed.items():
        if isinstance(value, bool):
            argv.append(f"--{name.replace('_', '-')}" if value else f"--no-{name.replace('_', '-')}")
        else:
            argv += [f"--{name.replace('_', '-')}", str(value)]
    config, _ = _parse(TrainConfig, argv + ["--set", "learning_rate=0.001"])
    assert {k: config[k] for k in changed} == changed
    assert config["overrides"] == {"learning_rate": 0.001}
    assert _parse(TrainConfig, ["--action-space", "joint_position", "--clearance-mm", "2", "--seed", "0", "--epochs", "9"])[0]["epochs"] == 9


def test_every_field_is_in_the_apis_create_schema_and_the_meta_defaults(tmp_path):
    from app.main import create_app
    from app.settings import Settings

    assert FIELDS <= set(RunCreate.model_fields)
    properties = create_app(Settings(data_dir=tmp_path)).openapi()["components"]["schemas"]["RunCreate"]["properties"]
    assert FIELDS <= set(properties)
    assert set(run_defaults()) == {n for n, f in TrainConfig.model_fields.items() if not f.is_required()}


def test_every_field_but_the_budgets_and_overrides_is_a_grid_key():
    assert set(GRID_KEYS) == FIELDS - {"total_timesteps", "epochs", "overrides"}


def test_the_ui_run_form_has_an_input_for_every_field():
    js = (ROOT / "static" / "js" / "views" / "submit.js").read_text()
    form = js[js.index('<form id="run-form"'):js.index("</form>", js.index('<form id="run-form"'))]
    names = set(re.findall(r'name="([a-z_]+)"', form))
    # epochs: the form offers the env-step budget only
    assert FIELDS - {"epochs"} <= names, sorted(FIELDS - {"epochs"} - names)
    assert not re.search(r'name="(?!clearance_mm|seed|priority)[a-z_]+"[^>]*\bvalue="', form), "defaults come from /api/meta"


EPISODE_FIELDS = set(EpisodeResult.model_fields)


def test_every_episode_field_is_a_stored_column_of_the_same_nullability():
    from storage.models import EvaluationEpisode

    columns = {c.name: c for c in EvaluationEpisode.__table__.columns}
    assert set(columns) - {"id", "job_id", "recorded_episode_id"} == EPISODE_FIELDS
    for name, field in EpisodeResult.model_fields.items():
        optional = type(None) in getattr(field.annotation, "__args__", ())
        assert columns[name].nullable == optional, f"{name}: the column's nullability differs from the record's"


def test_a_stored_row_reads_back_as_the_record_and_the_api_serves_every_field():
    from app.schemas import EvaluationEpisodeOut
    from storage.models import EvaluationEpisode

    result = EpisodeResult(setting=20.0, episode=3, seed=5000003, success=True, episode_length=120, first_success_step=97,
                           final_goal_distance_mm=0.4, ee_offset_mm=12.5, physical_success=True, max_penetration_mm=0.2,
                           max_penetration_inserted_mm=0.1, disturbance_n=14.2, reference_success=False)
    assert set(result.model_dump()) == EPISODE_FIELDS and None not in result.model_dump().values(), "give the new field a value"
    row = EvaluationEpisode(**result.model_dump(), job_id=1, recorded_episode_id=9)
    assert EpisodeResult.model_validate(row) == result
    served = EvaluationEpisodeOut.model_validate(row).model_dump()
    assert served == {**result.model_dump(), "recorded_episode_id": 9}


def test_the_run_pages_episode_table_shows_every_episode_field():
    js = (ROOT / "static" / "js" / "views" / "run.js").read_text()
    row = js[js.index('class="evaluation-episode"'):]
    row = row[:row.index("</tr>")]
    shown = set(re.findall(r"\bx\.([a-z_]+)", row))
    assert EPISODE_FIELDS <= shown, sorted(EPISODE_FIELDS - shown)


def test_every_env_option_but_the_evaluations_is_a_run_option_and_reaches_the_env():
    import dataclasses

    from envs import EnvConfig
    from jobs.config import RUN_ENV_FIELDS

    env_fields = {f.name for f in dataclasses.fields(EnvConfig)}
    # controller_profile and record are the evaluations' and recordings'; terminate_on_success the preset's
    assert set(RUN_ENV_FIELDS) == env_fields - {"controller_profile", "record", "terminate_on_success"}
    config = TrainConfig(action_space="variable_impedance", clearance_mm=0.5, seed=0, preset="demos", initial_offset=0.05,
                         disturbance_n=3.0, peg_offset_mm=1.0, cartesian_orientation="fixed", joint_target="delta")
    assert config.env_options() == {**{n: getattr(config, n) for n in RUN_ENV_FIELDS}, "terminate_on_success": False}
    assert config.env_config() == EnvConfig(**config.env_options())
