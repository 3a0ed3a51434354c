"""What ``semcorr bench TASK`` reports: the per-seed summaries, success per test object, failure analysis (the
bench's columns and the task's), ``results.md`` and the success-rate figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from semcorr.bench.config import BenchConfig
from semcorr.bench.methods import METHODS
from semcorr.defaults import DEFAULT_D_THRES, DEFAULT_YAW_FRAME
from semcorr.paths import atomic_write_bytes, atomic_write_text


def summarise(per_seed: list[float]) -> dict[str, Any]:
    x = np.asarray(per_seed, float)
    stderr = float(x.std(ddof=1) / np.sqrt(len(x))) if len(x) > 1 else 0.0
    return {"mean": float(x.mean()), "stderr": stderr, "per_seed": [float(v) for v in x]}


def by_object(test_pool: list[tuple[Any, Any]], runs: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Mean success per test object over ``runs`` (records with ``test_pairs`` and ``per_pair``, indices into
    ``test_pool``): for each role (``"manipulator"``, ``"manipulandum"``), object name → mean over the test pairs
    it is in."""
    scores: dict[str, dict[str, list[float]]] = {"manipulator": {}, "manipulandum": {}}
    for r in runs:
        for j, success in zip(r["test_pairs"], r["per_pair"]):
            for role, obj in zip(scores, test_pool[j]):
                scores[role].setdefault(obj.name, []).append(float(success))
    return {role: {name: round(float(np.mean(v)), 4) for name, v in sorted(by.items())} for role, by in scores.items()}


def diagnostics(task, runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Failure analysis over the per-prediction ``details`` of ``runs`` (one method and shot count, all seeds):
    the number of predictions and of collisions, the median pose error of the models on their own training
    pairs (:func:`semcorr.bench.run.training_fit`), and the task plugin ``task``'s own figures
    (``Task.diagnostics``)."""
    details = [d for r in runs for d in r.get("details", [])]
    if not details:
        return {}
    out: dict[str, Any] = {"predictions": len(details), "collisions": sum(bool(d.get("collision")) for d in details)}
    fit = [f for r in runs for f in r.get("train_fit") or []]  # absent from records of earlier versions
    for key in ("rot_err_deg", "trans_err_mm"):
        out[f"train_fit_median_{key}"] = median_or_none(f[key] for f in fit)
    return {**out, **task.diagnostics(runs, details)}


def median_or_none(values, digits: int = 1) -> float | None:
    """The median of ``values`` rounded to ``digits`` (None when there are none): a failure-analysis figure."""
    values = list(values)
    return round(float(np.median(values)), digits) if values else None


def mean_or_none(values, digits: int = 3) -> float | None:
    """The mean of ``values`` rounded to ``digits`` (None when there are none)."""
    values = list(values)
    return round(float(np.mean(values)), digits) if values else None


def percent(value: float | None) -> str:
    """A fraction as a whole percentage for the report ("–" for None)."""
    return "–" if value is None else f"{100 * value:.0f} %"


def fit_text(d: dict[str, Any]) -> str:
    """The models' median pose error on their own training pairs (a :func:`diagnostics` entry) in words."""
    rot, trans = d.get("train_fit_median_rot_err_deg"), d.get("train_fit_median_trans_err_mm")
    return "–" if rot is None else f"{rot}° / {trans} mm"


#: what the "fit on training pairs" column means
FIT_NOTE = ("The last column is the models' median error on their own training pairs (no augmentation, no yaws): "
            "near the test errors, the model under-fits rather than fails to transfer.")


def _per_seed_lines(results: dict[str, Any]) -> list[str]:
    """The per-seed table of ``results.md``: each seed's training pairs (shared by all methods) and each
    method's success on them."""
    methods = list(results["methods"])
    from semcorr.registry import TASKS

    what = TASKS.load(results["task"]).success_noun
    lines = [f"Per seed (% of {what}; every method trains on the same pairs):", "",
             "| shots | seed | training pairs | " + " | ".join(f"`{m}`" for m in methods) + " |",
             "|---|---|---|" + "---|" * len(methods)]
    for k, per_seed_pairs in results.get("train_pairs", {}).items():
        for seed, pairs in enumerate(per_seed_pairs):
            cells = [f"{100 * results['methods'][m]['shots'][k]['per_seed'][seed]:.0f} %" for m in methods]
            lines.append(f"| {k} | {seed} | {', '.join(str(i) for i in pairs)} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _by_object_lines(results: dict[str, Any]) -> list[str]:
    """``results.md`` tables of success per test object, one per role with more than one object (e.g. per
    target mug for Mug-Pour), with the oracle pose's row as the ceiling."""
    table = results.get("by_object", {})
    oracle = table.get("oracle", {})
    lines: list[str] = []
    for role, of_role in oracle.items():
        names = list(of_role)
        if len(names) < 2:
            continue
        lines += [f"Success per test {role} (all seeds; the mean over the test pairs it is in):", "",
                  "| method | shots | " + " | ".join(f"`{n}`" for n in names) + " |",
                  "|---|---|" + "---|" * len(names),
                  "| oracle pose | – | " + " | ".join(f"{100 * of_role[n]:.0f} %" for n in names) + " |"]
        for method, by_k in table.items():
            if method == "oracle":
                continue
            for k, by_role in by_k.items():
                row = by_role.get(role, {})
                lines.append(f"| `{method}` | {k} | " + " | ".join(f"{100 * row[n]:.0f} %" if n in row else "–"
                                                                  for n in names) + " |")
        lines.append("")
    return lines


def _diagnostics_lines(cfg: BenchConfig, results: dict[str, Any]) -> list[str]:
    """``results.md``'s failure-analysis table: the task's (``Task.diagnostics_table``), or the bench's own."""
    diag = results.get("diagnostics", {})
    rows = [(m, k, diag[m][k]) for m in diag for k in diag[m] if diag[m][k]]
    if not rows:
        return []
    lines = cfg.task_plugin().diagnostics_table(rows)
    if not lines:
        lines = [f"Collisions at the predicted poses (all seeds). {FIT_NOTE}", "",
                 "| method | shots | collisions | fit on training pairs |", "|---|---|---|---|"]
        lines += [f"| `{m}` | {k} | {d['collisions']}/{d['predictions']} | {fit_text(d)} |" for m, k, d in rows]
    return [*lines, ""]


def _inputs_text(cfg: BenchConfig) -> str:
    """Each method's test input: where its regions come from and its re-estimation rounds."""
    def one(m: str) -> str:
        if METHODS[m].whole_objects:
            return f"`{m}` whole objects"
        rounds, source = cfg.rounds(m), cfg.region_source(m)
        source = f"`{cfg.profile.part_matcher}` matcher" if source == "matcher" else source
        what = f"whole objects with {source} regions as a cue" if METHODS[m].region_cue else f"{source} regions"
        return f"`{m}` {what}{f' + {rounds} re-estimation rounds' if rounds else ''}"

    return "; ".join(one(m) for m in cfg.methods)


def _test_objects_text(cfg: BenchConfig) -> str:
    """The test scenes' objects in words (empty for the benchmark's novel test family)."""
    if cfg.test_objects == "novel":
        return ""
    if cfg.user_objects:
        noun = cfg.task_plugin().object_noun
        return (f" **Test objects: the user's {noun} of `{cfg.test_objects}`** ({cfg.n_user_objects} objects), not "
                "the novel test family.")
    return (" **Test objects: the training family** (new scenes of the training pairs, seeds 1000 + j), not the"
            " novel test family.")


def _refine_text(cfg: BenchConfig) -> str:
    if not cfg.refine:
        return "off"
    return "on" if cfg.refine_contact_radius is None else f"on (contact radius {cfg.refine_contact_radius:g} m)"


def _max_points_text(cfg: BenchConfig) -> str:
    return f"; at most {cfg.max_points} model points per test region" if cfg.max_points is not None else ""


def _scale_text(cfg: BenchConfig) -> str:
    """The training-time scale augmentation in words (empty when off)."""
    a = cfg.profile.scale_augment
    return f", scale augmentation: 1/{1 + a:g}–{1 + a:g}" if a else ""


def _yaw_frame_text(cfg: BenchConfig) -> str:
    """The models' input yaw in words (empty for the default)."""
    if cfg.profile.yaw_frame == DEFAULT_YAW_FRAME:
        return ""
    return ", input yaw: fixed by the layout (the manipulator's centroid on +x; test-time yaws skipped)"


def _d_thres_text(cfg: BenchConfig) -> str:
    """The regions' contact threshold in words (empty for the default)."""
    if cfg.d_thres == DEFAULT_D_THRES:
        return ""
    return f", contact threshold: {100 * cfg.d_thres:g} cm (default {100 * DEFAULT_D_THRES:g} cm)"


def _feature_image_text(cfg: BenchConfig) -> str:
    """What the feature methods' backbone runs on, in words (empty for the colour image)."""
    image = cfg.profile.feature_image
    if image == "rgb":
        return ""
    what = {"shaded": "the shaded depth", "rgb+shaded": "the colour image and the shaded depth, side by side",
            "rgb-mean": "the colour image, averaged over it and 8 photometric copies"}[image]
    return f", feature methods' backbone on {what}"


def _feature_training_text(cfg: BenchConfig) -> str:
    """The feature methods' training options in words: the descriptors' projection, the photometric copies, the
    noise and the dropout (empty when all are off)."""
    k = cfg.profile.feature_pca
    text = f", feature methods' descriptors projected on their {k} principal directions" if k else ""
    copies = cfg.profile.feature_copies
    text += (f", feature methods trained on {copies} photometric copies of each demonstration's image too"
             if copies else "")
    if cfg.profile.feature_noise:
        text += f", feature methods' training descriptors turned by noise of norm {cfg.profile.feature_noise:g}"
    if cfg.profile.feature_dropout:
        text += (f", feature methods' training samples without descriptors with probability "
                 f"{cfg.profile.feature_dropout:g}")
    return text


def _depth_noise_text(cfg: BenchConfig) -> str:
    """The simulated depth noise in words (empty when off)."""
    if not cfg.depth_noise:
        return ""
    return f", depth noise: {1000 * cfg.depth_noise:g} mm at 1 m (growing with the range squared)"


def _equivariant_text(cfg: BenchConfig) -> str:
    """Which methods' models are equivariant by construction, in words (empty when none is)."""
    names = [m for m in cfg.methods if METHODS[m].se3_equivariant]
    if not names:
        return ""
    return (f" ({', '.join(f'`{m}`' for m in names)}: equivariant by construction, so 1 yaw and no rotation "
            f"augmentation in training)")


def _normals_text(cfg: BenchConfig) -> str:
    """Our model's normal inputs in words (empty when off)."""
    k = cfg.profile.model_kwargs.get("semcorr", {}).get("normals_k", 0)
    return f", our model's inputs: points and normals ({k} neighbours)" if k else ""


def write_report(cfg: BenchConfig, out: Path, results: dict[str, Any]) -> None:
    """``results.md`` (table beside the paper's numbers) and ``success_vs_shots.png`` (Fig. 5 left)."""
    task = cfg.task_plugin()
    paper = task.paper.get(cfg.setting, {})
    cols = [str(k) for k in cfg.shots]
    lines = [f"# {cfg.task} ({cfg.setting}), profile {cfg.profile_name}{', quick' if cfg.quick else ''}", "",
             f"Success rate (mean ± standard error over seeds, {len(cfg.test_indices())} test pairs each); "
             f"backbone `{cfg.profile.backbone}`, {cfg.profile.steps} steps, refine: {_refine_text(cfg)}, "
             f"test-time yaws: {cfg.yaws}{_equivariant_text(cfg)}{_max_points_text(cfg)}{_scale_text(cfg)}{_feature_image_text(cfg)}{_feature_training_text(cfg)}{_depth_noise_text(cfg)}{_normals_text(cfg)}{_yaw_frame_text(cfg)}{_d_thres_text(cfg)}; "
             f"test input: {_inputs_text(cfg)}.{task.describe()}{_test_objects_text(cfg)} Oracle pose: {100 * results['oracle']['mean']:.0f} %.", "",
             "| method | " + " | ".join(f"{k}-shot" for k in cols) + " | paper |",
             "|---|" + "---|" * (len(cols) + 1)]
    for method, res in results["methods"].items():
        cells = [f"{100 * res['shots'][k]['mean']:.0f} ± {100 * res['shots'][k]['stderr']:.0f} %"
                 f" (n={len(res['shots'][k]['per_seed'])})" if k in res["shots"] else "–" for k in cols]
        ref = paper.get(method, {})
        ref_text = ", ".join(f"{k + '-shot ' if k else ''}{100 * v:.0f} %" for k, v in ref.items()) or "–"
        lines.append(f"| {METHODS[method].label} (`{method}`) | " + " | ".join(cells) + f" | {ref_text} |")
    lines += ["", *([task.paper_note, ""] if task.paper_note else [])]
    lines += _per_seed_lines(results)
    lines += _by_object_lines(results)
    lines += _diagnostics_lines(cfg, results)
    atomic_write_text(out / "results.md", "\n".join(lines))
    curves = {METHODS[m].label: [(int(k), res["shots"][k]) for k in cols if k in res["shots"]]
              for m, res in results["methods"].items()}
    plot_success(curves, "number of demonstrations", f"{cfg.task} ({cfg.setting})", out / "success_vs_shots.png")


def plot_success(curves: dict[str, list[tuple[float, dict[str, float]]]], xlabel: str, title: str,
                 path: Path) -> None:
    """A success-rate figure with standard-error bands (as the paper's Fig. 5), written atomically as PNG.

    ``curves``: label → [(x, summary)], ``summary`` as :func:`summarise` gives it (success as a fraction 0–1);
    the x values are the ticks."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for label, points in curves.items():
        xs = [x for x, _ in points]
        mean = np.array([s["mean"] for _, s in points])
        err = np.array([s["stderr"] for _, s in points])
        line, = ax.plot(xs, 100 * mean, marker="o", label=label)
        ax.fill_between(xs, 100 * (mean - err), 100 * (mean + err), color=line.get_color(), alpha=0.2)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (%)")
    ax.set_xticks(sorted({x for points in curves.values() for x, _ in points}))
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend(fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
