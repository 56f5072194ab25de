"""A run's folder is one layout (``jobs.artifacts.RunLayout``): what a trained run holds, what the store's keys
name and what the scripts read are its paths."""

from pathlib import Path, PurePosixPath

from jobs.artifacts import RUN_FILES, RunLayout, counters_key, run_artifact_key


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
