"""A run's folder is one layout (``jobs.artifacts.RunLayout``): what a trained run holds, what the store's keys
name and what the scripts read are its paths."""

import re
from pathlib import Path, PurePosixPath

import pytest

from jobs.artifacts import RUN_FILES, RunLayout, counters_key, evaluation_model, run_artifact_key


def test_the_store_keys_are_the_layouts_paths_under_the_runs_prefix():
    rel = RunLayout()
    assert run_artifact_key(7, "final") == f"runs/7/{rel.model}"
    assert run_artifact_key(7, "latest") == f"runs/7/{rel.checkpoint_model('latest')}"
    assert run_artifact_key(7, "best") == f"runs/7/{rel.checkpoint_model('best')}"
    assert counters_key(7, "best") == "runs/7/checkpoints/best/counters.json"
    assert counters_key(7, "latest") == run_artifact_key(7, "counters")
    assert isinstance(RunLayout(Path("/d")).latest, Path) and isinstance(rel.latest, PurePosixPath)


def test_a_trained_run_holds_exactly_the_files_the_layout_names(trained_run):
    settings, run_id, _ = trained_run
    folder = Path(settings.resolved_artifacts_dir) / f"runs/{run_id}"
    held = {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}
    # every file is one the layout names; the best model only where an evaluation inserted (a smoke run never does)
    assert held <= set(RUN_FILES.values()) | {str(RunLayout().config), str(RunLayout().metrics)}, held
    assert set(RUN_FILES.values()) - {RUN_FILES["best_model"]} <= held, held
    layout = RunLayout(folder)
    for path in (layout.model, layout.latest / layout.COUNTERS, layout.latest / layout.REPLAY_BUFFER):
        assert path.is_file(), path


@pytest.mark.parametrize(("held", "choice", "expected"), [
    ({"final", "latest", "best"}, "auto", "final"),
    ({"latest"}, "auto", "latest"),  # a run still training: its latest checkpoint
    ({"latest"}, None, "latest"),
    ({"final", "latest", "best"}, "best", "best"),
    ({"final", "latest"}, "best", "final"),  # finished without ever inserting: its final model stands for its best
    ({"final", "latest", "best"}, "latest", "latest"),
])
def test_an_evaluation_reads_the_model_its_choice_names(held, choice, expected):
    keys = {run_artifact_key(3, c) for c in held}
    assert evaluation_model(3, choice, keys.__contains__) == expected


@pytest.mark.parametrize(("held", "choice", "missing"), [
    (set(), "auto", "neither a final model nor a checkpoint"),
    ({"latest"}, "best", "no best model (runs/3/checkpoints/best/model.zip is missing)"),  # still training: no stand-in
    ({"final"}, "latest", "no latest model"),
])
def test_a_missing_model_is_named(held, choice, missing):
    keys = {run_artifact_key(3, c) for c in held}
    with pytest.raises(FileNotFoundError, match=re.escape(missing)):
        evaluation_model(3, choice, keys.__contains__)
