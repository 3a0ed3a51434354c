"""Success against the contact threshold of the regions of interaction (the paper's Fig. 5 right), from
``semcorr bench`` runs that differ only in ``--d-thres``: prints a table, writes JSON and a figure.

    for d in 0.03 0.06 0.10; do
      semcorr bench mug-pour --shots 1 --seeds 5 --methods semcorr,semcorr-nosem --d-thres $d --out runs/d$d
    done
    python benchmarks/contact_threshold.py runs/d0.03 runs/d0.06 runs/d0.10 --out runs/threshold

Writes ``OUT/contact_threshold.json`` (``{"task", "setting", "shots", "runs", "methods": {METHOD: [{"d_thres",
"mean", "stderr", "per_seed"}, ...]}}``: thresholds in metres, success as a fraction 0–1, the runs in order of
their threshold) and ``OUT/success_vs_threshold.png`` (mean ± standard error over seeds). The runs must agree
on everything else their ``results.json`` records (task, setting, backbone, steps, the other training settings,
test and training pairs, test-time settings), and each must have its own threshold.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from semcorr.bench.methods import METHODS
from semcorr.bench.report import plot_success
from semcorr.paths import atomic_write_text

#: the fields of results.json that are not settings: the outcomes, the threshold itself, and the training
#: pairs (compared at the chosen shots only). The runs must agree on every other field, so a setting the
#: bench records later is compared too
NOT_SETTINGS = {"methods", "diagnostics", "train_pairs", "by_object", "oracle", "runs", "seconds", "d_thres"}


def load_run(folder: Path) -> dict[str, Any]:
    """The ``results.json`` of a ``semcorr bench`` output folder; ``ValueError`` saying what is missing."""
    path = folder / "results.json"
    if not path.is_file():
        raise ValueError(f"{path}: no such file; give the --out folder of a finished `semcorr bench` run")
    try:
        results = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc})") from None
    for needed in ("d_thres", "training"):
        if needed not in results:
            raise ValueError(f"{path}: has no {needed!r} (written by an earlier version); run the same `semcorr "
                             "bench` command again on this folder (finished runs are not redone) to rewrite it")
    return results


def settings(results: dict[str, Any], methods: list[str]) -> dict[str, Any]:
    """The fields of a run's ``results.json`` that the comparison holds fixed: all but :data:`NOT_SETTINGS`,
    with the re-estimation rounds of ``methods`` only."""
    fixed = {k: v for k, v in results.items() if k not in NOT_SETTINGS}
    fixed["reestimate"] = {m: results.get("reestimate", {}).get(m) for m in methods}
    return fixed


def collect(folders: list[Path], shots: int, methods: list[str] | None = None) -> dict[str, Any]:
    """Success at ``shots`` shots per method and threshold over the bench runs in ``folders``.

    ``methods``: default, those every run has. ``ValueError`` when a run lacks a method or shot count, when
    two runs share a threshold, or when they differ in anything but the threshold (the field is named)."""
    if not folders:
        raise ValueError("give at least one `semcorr bench` output folder")
    runs = sorted(((f, load_run(f)) for f in folders), key=lambda fr: fr[1]["d_thres"])
    first_folder, first = runs[0]
    if methods is None:
        methods = [m for m in first["methods"] if all(m in r["methods"] for _, r in runs)]
        if not methods:
            raise ValueError("the runs have no method in common; pass --methods")
    base = settings(first, methods)
    for folder, results in runs:
        mine = settings(results, methods)
        for key in sorted(mine.keys() | base.keys()):
            if mine.get(key) != base.get(key):
                raise ValueError(f"{folder / 'results.json'}: {key} is {mine.get(key)!r}, but "
                                 f"{first_folder / 'results.json'} has {base.get(key)!r}; the runs may differ in "
                                 "--d-thres only")
        for m in methods:
            if str(shots) not in results["methods"].get(m, {}).get("shots", {}):
                raise ValueError(f"{folder / 'results.json'}: no {shots}-shot result of {m!r}; run `semcorr bench` "
                                 f"there with --methods {m} --shots {shots}")
        if results["train_pairs"].get(str(shots)) != first["train_pairs"].get(str(shots)):
            raise ValueError(f"{folder / 'results.json'}: other {shots}-shot training pairs than "
                             f"{first_folder / 'results.json'} (another --seeds or pool); the runs must share them")
    thresholds = [r["d_thres"] for _, r in runs]
    if len(set(thresholds)) < len(thresholds):
        raise ValueError(f"two runs have the same contact threshold ({thresholds} m); give one run per threshold")
    return {"task": first["task"], "setting": first["setting"], "shots": shots,
            "runs": [str(f) for f, _ in runs],
            "methods": {m: [{"d_thres": r["d_thres"], **r["methods"][m]["shots"][str(shots)]} for _, r in runs]
                        for m in methods}}


def table(summary: dict[str, Any]) -> str:
    """The summary as a Markdown table: one row per threshold, one column per method."""
    methods = list(summary["methods"])
    rows = ["| contact threshold | " + " | ".join(f"`{m}`" for m in methods) + " |",
            "|---|" + "---|" * len(methods)]
    for i, point in enumerate(next(iter(summary["methods"].values()))):
        cells = [summary["methods"][m][i] for m in methods]
        rows.append(f"| {100 * point['d_thres']:g} cm | " + " | ".join(
            f"{100 * c['mean']:.0f} ± {100 * c['stderr']:.0f} % (n={len(c['per_seed'])})" for c in cells) + " |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="`semcorr bench` output folders, one per --d-thres")
    ap.add_argument("--out", required=True, type=Path, help="folder for contact_threshold.json and the figure")
    ap.add_argument("--shots", type=int, default=1, help="the shot count to compare (default 1, as the paper)")
    ap.add_argument("--methods", default=None, help="comma-separated (default: every method all runs have)")
    args = ap.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()] if args.methods else None
    try:
        summary = collect(args.runs, args.shots, methods)
    except ValueError as exc:
        print(f"contact_threshold: {exc}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out / "contact_threshold.json", json.dumps(summary, indent=2))
    curves = {METHODS[m].label if m in METHODS else m: [(100 * p["d_thres"], p) for p in points]
              for m, points in summary["methods"].items()}
    plot_success(curves, "contact threshold (cm)",
                 f"{summary['task']} ({summary['setting']}), {summary['shots']}-shot",
                 args.out / "success_vs_threshold.png")
    print(f"{summary['task']} ({summary['setting']}), {summary['shots']}-shot; mean ± standard error over seeds")
    print(table(summary))
    print(f"wrote {args.out / 'contact_threshold.json'} and {args.out / 'success_vs_threshold.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
