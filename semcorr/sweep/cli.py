"""``semcorr sweep SWEEP.yaml [--trials N] [--storage URL] [--study NAME] [--out DIR] [--jobs N]``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="semcorr sweep",
        description="Run (or resume) the Optuna study of a sweep file: every trial a W&B offline run in the sweep's "
                    "folder; at the end a table of the trials, best.yaml (a config for `semcorr fit --config` and "
                    "`semcorr bench --config`) and pictures. Running the same command on several machines with "
                    "one --storage URL makes them workers of one study. See docs/sweeps.md.")
    p.add_argument("sweep", type=Path, help="the sweep file (sweeps/*.yaml)")
    p.add_argument("--trials", type=int, default=None, metavar="N",
                   help="the study's budget of finished trials (default: the file's `trials`; 0: only the report)")
    p.add_argument("--storage", default=None, metavar="URL",
                   help="Optuna storage URL (default: sqlite:///OUT/study.db; e.g. "
                        "postgresql+psycopg://USER@HOST:PORT/DB for workers on several machines)")
    p.add_argument("--study", default=None, metavar="NAME", help="study name (default: the file's `study`)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="the sweep's folder: trials, W&B runs, report (default runs/sweep-<study>)")
    p.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="worker processes on this machine, each with cpu_count/N threads (default 1)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Exit 0 when the study has its trials; 130 / 143 when SIGINT / SIGTERM stopped it (the trial in progress is
    then FAIL and queued again: the same command resumes); errors in the input exit 2 before any trial."""
    from semcorr.sweep.definition import load_sweep
    from semcorr.sweep.runner import SweepInterrupted, SweepOptions, run_sweep

    ns = parser().parse_args(argv)
    definition = load_sweep(ns.sweep)
    try:
        run_sweep(definition, SweepOptions(trials=ns.trials, storage=ns.storage, study=ns.study, out=ns.out,
                                           jobs=ns.jobs), log=lambda line: print(line, flush=True))
    except SweepInterrupted as exc:
        print(f"semcorr sweep: {exc}", file=sys.stderr, flush=True)
        return exc.exit_code
    return 0
