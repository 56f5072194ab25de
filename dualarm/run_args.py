"""The training-config options shared by `dualarm train` (local) and `dualarm submit` (through the API), derived
from ``jobs.config.TrainConfig``: a field added there is an option here without another edit."""

from __future__ import annotations

import argparse
import json
from typing import Literal, get_args, get_origin

from jobs.config import TrainConfig


# What the command line takes besides the config's own fields: the budget pair is one option or the other
BUDGET = ("total_timesteps", "epochs")


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _add_field(group, name: str, field) -> None:
    """One ``TrainConfig`` field as an option: its flag, type, choices, default and help from the model. An option
    not given is left out of the config (``argparse.SUPPRESS``), so that the preset's run options
    (``jobs/presets/recipe.toml``) and then the field's default apply, as they do to an API request without it."""
    annotation, help_ = field.annotation, field.description
    if annotation is bool:  # --x / --no-x: a preset may switch on what is off by default, and a run off again
        group.add_argument(_flag(name), action=argparse.BooleanOptionalAction, default=argparse.SUPPRESS,
                           help=f"{help_} ({'on' if field.default else 'off'} by default, or the preset's)")
        return
    options = {"help": help_}
    if field.is_required():
        options["required"] = True
    else:
        options["default"] = argparse.SUPPRESS
        if field.default is not None:
            options["help"] = f"{help_} (default {field.default}, or the preset's)"
    args = [a for a in get_args(annotation) if a is not type(None)]
    if get_origin(annotation) is Literal:
        options["choices"] = list(get_args(annotation))
    elif annotation in (int, float):
        options["type"] = annotation
    elif len(args) == 1 and args[0] in (int, float):  # int | None: a budget
        options["type"] = args[0]
    else:
        raise TypeError(f"TrainConfig.{name}: no command-line form for {annotation!r}")
    group.add_argument(_flag(name), **options)


def add_run_config_args(p: argparse.ArgumentParser, model: type[TrainConfig] = TrainConfig) -> None:
    """Every field of ``model`` (``TrainConfig``: declared once, in ``jobs.config``) as an option, and ``--set``
    for its preset overrides."""
    budget = p.add_mutually_exclusive_group()
    for name, field in model.model_fields.items():
        if name != "overrides":
            _add_field(budget if name in BUDGET else p, name, field)
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a preset value, e.g. --set learning_rate=3e-4")


def parse_overrides(pairs: list[str]) -> dict:
    """``--set key=value`` pairs -> a dict for ``SacOverrides`` (which validates names, types and ranges)."""
    out = {}
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects key=value (got {pair!r})")
        try:
            out[key] = json.loads(raw)  # numbers, lists ([256, 256]), true/false
        except json.JSONDecodeError:
            out[key] = raw  # a bare word such as auto or episode
    return out


def run_config_from_args(args: argparse.Namespace, model: type[TrainConfig] = TrainConfig) -> dict:
    """The config the options name (a dict for ``model``, which validates it)."""
    config = {name: getattr(args, name) for name in model.model_fields if name not in ("overrides", *BUDGET) and hasattr(args, name)}
    config["overrides"] = parse_overrides(args.set or [])
    for name in BUDGET:
        if getattr(args, name, None) is not None:
            config[name] = getattr(args, name)
    return config
