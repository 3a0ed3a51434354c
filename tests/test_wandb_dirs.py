"""W&B's folders point into the run folder for the block only, and pointing them there writes nothing."""

from __future__ import annotations

import os

from semcorr.wandb_run import WANDB_DIR_VARS, wandb_dirs


def test_variables_point_into_the_run_folder_and_are_restored(tmp_path, monkeypatch):
    for name in WANDB_DIR_VARS:
        monkeypatch.delenv(name, raising=False)
    run_dir = tmp_path / "not" / "yet" / "made"
    with wandb_dirs(run_dir) as changed:
        assert not (tmp_path / "not").exists()  # a command refused here leaves no folder behind
        assert set(changed) == set(WANDB_DIR_VARS)
        for name, sub in WANDB_DIR_VARS.items():
            assert os.environ[name] == str((run_dir / sub).resolve())
    for name in WANDB_DIR_VARS:
        assert name not in os.environ


def test_user_set_variables_are_kept(tmp_path, monkeypatch):
    name = next(iter(WANDB_DIR_VARS))
    monkeypatch.setenv(name, str(tmp_path / "mine"))
    with wandb_dirs(tmp_path / "run") as changed:
        assert name not in changed
        assert os.environ[name] == str(tmp_path / "mine")
    assert os.environ[name] == str(tmp_path / "mine")
