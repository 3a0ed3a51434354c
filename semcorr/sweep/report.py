"""The report of a study, written into the sweep's folder after every worker's run (and by ``--trials 0``).

- a table of the trials (rich; printed, and saved as ``trials.txt``) and ``trials.json``;
- ``best.yaml``: the best trial's parameters as a config that ``semcorr fit --config`` and ``semcorr bench …
  --config`` accept as it is (the command lines are in its header);
- ``objective_vs_<key>.png``: the objective against each parameter (pruned trials at their last reported value);
- for a success study over the contact threshold, ``success_vs_threshold.png`` / ``.json``: each method's
  success on the validation pairs against ``d_thres`` (the paper's Fig. 5 right), trials pooled per threshold
  rounded to one significant digit in cm.
"""

from __future__ import annotations

import io
import json
import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from semcorr.paths import atomic_write_bytes, atomic_write_text
from semcorr.sweep.keys import nest
from semcorr.sweep.space import to_yaml

if TYPE_CHECKING:
    from semcorr.sweep.runner import ResolvedSweep

D_THRES = "data.roi_kwargs.d_thres"


def objective_label(sweep: ResolvedSweep) -> str:
    o = sweep.definition.objective
    if o.kind == "fit":
        return o.metric
    if o.kind == "success":
        return "success on validation pairs"
    return "objective"


def mean_success(trial) -> dict[str, float]:
    """Method → mean success over its (shots, seed) runs so far (a success trial's ``success`` record)."""
    out = {}
    for method, by_shots in (trial.user_attrs.get("success") or {}).items():
        values = [v for vs in by_shots.values() for v in vs]
        if values:
            out[method] = float(np.mean(values))
    return out


def last_value(trial) -> float | None:
    """A trial's value, or a pruned trial's last reported value."""
    if trial.value is not None:
        return float(trial.value)
    if trial.intermediate_values:
        return float(trial.intermediate_values[max(trial.intermediate_values)])
    return None


def rows(study) -> list[dict[str, Any]]:
    """``trials.json``: one entry per trial."""
    out = []
    for t in study.get_trials(deepcopy=False):
        attrs = dict(t.user_attrs)
        out.append({"number": t.number, "state": t.state.name, "value": t.value, "params": dict(t.params),
                    "intermediate": {str(k): v for k, v in sorted(t.intermediate_values.items())},
                    "seconds": attrs.pop("seconds", None), "attrs": attrs})
    return out


def _note(t, retried: dict[int, str]) -> str:
    """Why a trial ended as it did, or why it exists (``retried``: failed trial number → why it was retried)."""
    a = t.user_attrs
    if a.get("error"):
        return a["error"][:80]
    if a.get("interrupted"):
        return a["interrupted"]
    if t.state.name == "FAIL" and t.number in retried:
        return retried[t.number]
    if t.state.name == "PRUNED" and t.intermediate_values:
        return f"pruned at step {max(t.intermediate_values)}"
    if "retry_of" in a:
        return f"retry of trial {a['retry_of']}"
    if a.get("enqueued"):
        return "enqueued"
    return ""


def retried(trials) -> dict[int, str]:
    """Failed trial number → the reason its parameters were queued again (from the retries' records)."""
    out = {}
    for t in trials:
        reason = t.user_attrs.get("retry_reason", "")
        number, _, why = reason.partition(": ")
        if number.startswith("trial ") and number[6:].isdigit():
            out[int(number[6:])] = why
    return out


def table(study, sweep: ResolvedSweep):
    from rich.table import Table

    keys = [p.key for p in sweep.definition.space]
    trials = study.get_trials(deepcopy=False)
    methods = list(dict.fromkeys(m for t in trials for m in mean_success(t)))
    best = _best(study)
    t_ = Table(title=f"study {sweep.study}: {objective_label(sweep)} ({sweep.definition.objective.direction})",
               title_justify="left")
    for col in ("trial", "state", "value", *keys, *(f"success {m}" for m in methods), "s", "note"):
        t_.add_column(col, overflow="fold")
    why = retried(trials)
    for t in trials:
        value = last_value(t)
        success = mean_success(t)
        mark = " *" if best is not None and t.number == best.number else ""
        t_.add_row(str(t.number) + mark, t.state.name, "–" if value is None else f"{value:.4g}",
                   *(_fmt(t.params.get(k)) for k in keys),
                   *(f"{100 * success[m]:.0f} %" if m in success else "–" for m in methods),
                   f"{t.user_attrs.get('seconds', 0):.0f}", _note(t, why))
    return t_


def _fmt(value: Any) -> str:
    if value is None:
        return "–"
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _best(study):
    try:
        return study.best_trial
    except ValueError:
        return None


def _relative(path: Path) -> str:
    """``path`` relative to the current folder when it lies inside it, else absolute."""
    path = Path(path).resolve()
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def best_yaml(study, sweep: ResolvedSweep) -> str | None:
    """The best trial's parameters as a config, with how it was found and how to use it in the header."""
    best = _best(study)
    if best is None:
        return None
    d = sweep.definition
    finished = sum(t.state.name in ("COMPLETE", "PRUNED") for t in study.get_trials(deepcopy=False))
    here = _relative(sweep.out / "best.yaml")
    lines = [f"# The best parameters of study {sweep.study!r} ({_relative(d.path)}): trial {best.number} of {finished} "
             f"finished, {objective_label(sweep)} {best.value:.4g} ({d.objective.direction}).",
             "# A config as `semcorr fit --config` and `semcorr bench ... --config` read it, e.g.:"]
    if d.objective.kind == "fit" and d.base_configs:
        base = " ".join(f"--config {_relative(c)}" for c in d.base_configs)
        lines.append(f"#   semcorr fit {base} --config {here}")
    else:
        lines.append(f"#   semcorr fit --config configs/fit.yaml --config {here} --data.demos '[...]'")
    if d.objective.kind == "success":
        lines.append(f"#   semcorr bench {shlex.join(d.objective.bench)} --config {here} --out runs/bench-{sweep.study}"
                     "   (the test pairs: a held-out check)")
    else:
        lines.append(f"#   semcorr bench mug-pour --config {here} --out runs/bench-{sweep.study}")
    return to_yaml(nest(dict(best.params)), "\n".join(lines) + "\n")


def _savefig(fig, path: Path) -> None:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def plot_params(study, sweep: ResolvedSweep) -> list[Path]:
    """``objective_vs_<key>.png`` per parameter: complete trials coloured by number, pruned ones grey at their
    last reported value, the best one starred."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    trials = [t for t in study.get_trials(deepcopy=False) if t.state.name in ("COMPLETE", "PRUNED")]
    best = _best(study)
    paths = []
    for p in sweep.definition.space:
        fig, ax = plt.subplots(figsize=(5, 3.6))
        categories = [str(c) for c in p.choices] if p.choices is not None else None

        def x_of(t):
            v = t.params.get(p.key)
            return categories.index(str(v)) if categories is not None else v

        done = [t for t in trials if t.state.name == "COMPLETE" and p.key in t.params]
        pruned = [t for t in trials if t.state.name == "PRUNED" and p.key in t.params and last_value(t) is not None]
        if done:
            sc = ax.scatter([x_of(t) for t in done], [t.value for t in done], c=[t.number for t in done],
                            cmap="viridis", s=28, label="complete", zorder=3)
            fig.colorbar(sc, ax=ax, label="trial")
        if pruned:
            ax.scatter([x_of(t) for t in pruned], [last_value(t) for t in pruned], marker="x", color="grey",
                       label="pruned (last value)", zorder=2)
        if best is not None and p.key in best.params:
            ax.scatter([x_of(best)], [best.value], marker="*", s=220, facecolor="none", edgecolor="red",
                       label=f"best (trial {best.number})", zorder=4)
        if categories is not None:
            ax.set_xticks(range(len(categories)), categories)
        elif p.log:
            ax.set_xscale("log")
        ax.set_xlabel(p.key)
        ax.set_ylabel(objective_label(sweep))
        ax.set_title(f"{sweep.study}: {objective_label(sweep)} against {p.key.rsplit('.', 1)[-1]}", fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        path = sweep.out / f"objective_vs_{p.key}.png"
        _savefig(fig, path)
        paths.append(path)
    return paths


def threshold_bin(d_thres: float) -> float:
    """A contact threshold in metres → its bin in cm: one significant digit (1.2 cm → 1, 4.6 cm → 5)."""
    return float(f"{100 * d_thres:.1g}")


def success_vs_threshold(study, sweep: ResolvedSweep) -> dict[str, Any] | None:
    """Success per method against the contact threshold (complete and pruned trials; their per-seed successes
    pooled per bin of :func:`threshold_bin`); None unless a success study has the threshold in its space."""
    d = sweep.definition
    if d.objective.kind != "success" or D_THRES not in {p.key for p in d.space}:
        return None
    from semcorr.bench.report import summarise

    pooled: dict[tuple[str, str], dict[float, dict[str, list]]] = {}
    for t in study.get_trials(deepcopy=False):
        if t.state.name not in ("COMPLETE", "PRUNED") or D_THRES not in t.params:
            continue
        for method, by_shots in (t.user_attrs.get("success") or {}).items():
            for shots, values in by_shots.items():
                if values:
                    cell = pooled.setdefault((method, shots), {}).setdefault(threshold_bin(t.params[D_THRES]),
                                                                            {"values": [], "trials": []})
                    cell["values"] += values
                    cell["trials"].append(t.number)
    curves = {}
    for (method, shots), bins in pooled.items():
        curves[f"{method}/{shots}"] = {"method": method, "shots": int(shots), "points": [
            {"d_thres_cm": x, **summarise(bins[x]["values"]), "trials": bins[x]["trials"]} for x in sorted(bins)]}
    return {"study": sweep.study, "task": d.objective.task, "bins": "cm, one significant digit", "curves": curves}


def plot_threshold(summary: dict[str, Any], path: Path) -> None:
    from semcorr.bench.methods import METHODS
    from semcorr.bench.report import plot_success

    curves_in = summary["curves"]
    several_shots = len({c["shots"] for c in curves_in.values()}) > 1
    curves = {}
    for c in curves_in.values():
        label = METHODS[c["method"]].label if c["method"] in METHODS else c["method"]
        if several_shots:
            label += f", {c['shots']}-shot"
        curves[label] = [(p["d_thres_cm"], p) for p in c["points"]]
    shots = sorted({c["shots"] for c in curves_in.values()})
    plot_success(curves, "contact threshold (cm)",
                 f"{summary['task']}, {'/'.join(map(str, shots))}-shot, validation pairs ({summary['study']})", path)


def write_report(study, sweep: ResolvedSweep, log=print) -> dict[str, Any]:
    """Write every file of the report and print the table; returns a summary (``best``, ``counts``,
    ``files``)."""
    from collections import Counter

    from rich.console import Console

    out = sweep.out
    files = []
    tab = table(study, sweep)
    Console().print(tab)
    recorder = Console(file=io.StringIO(), width=200, record=True)
    recorder.print(tab)
    files.append(atomic_write_text(out / "trials.txt", recorder.export_text()))
    files.append(atomic_write_text(out / "trials.json", json.dumps(rows(study), indent=1)))
    text = best_yaml(study, sweep)
    if text is not None:
        files.append(atomic_write_text(out / "best.yaml", text))
    files += plot_params(study, sweep)
    threshold = success_vs_threshold(study, sweep)
    if threshold and threshold["curves"]:
        files.append(atomic_write_text(out / "success_vs_threshold.json", json.dumps(threshold, indent=1)))
        plot_threshold(threshold, out / "success_vs_threshold.png")
        files.append(out / "success_vs_threshold.png")
    best = _best(study)
    counts = dict(Counter(t.state.name for t in study.get_trials(deepcopy=False)))
    summary = {"study": sweep.study, "counts": counts, "files": [str(f) for f in files],
               "best": None if best is None else {"number": best.number, "value": best.value,
                                                  "params": dict(best.params)}}
    if best is not None:
        log(f"[sweep {sweep.study}] best: trial {best.number}, {objective_label(sweep)} {best.value:.4g}; "
            f"{out / 'best.yaml'}")
    else:
        log(f"[sweep {sweep.study}] no complete trial yet; report in {out}")
    return summary
