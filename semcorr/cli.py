"""The ``semcorr`` command.

``fit``/``validate``/``test`` come from LightningCLI (typed component injection, YAML configs under
``configs/``, the resolved config saved in every run folder); ``plugins`` and ``bench`` are ours.
``--plugin NAME`` is shorthand for ``--data.backbone NAME``: it selects the feature backbone.

Every function takes ``args`` (a list of strings, default ``sys.argv[1:]``) so tests call the CLI
in-process: ``semcorr.cli.main(["plugins", "list", "--json"])``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path
from typing import Any

LIGHTNING_SUBCOMMANDS = ("fit", "validate", "test")
#: commands that, run from the command line, leave the process at once when done (no interpreter teardown)
FAST_EXIT_COMMANDS = ("predict",)

#: ``semcorr bench NAME`` → ``module:function`` taking ``argv`` and returning an exit code
BENCHMARKS: dict[str, tuple[str, str]] = {
    "train-speed": ("semcorr.bench.train_speed:main", "training speed of the cross-pose models (ms/step)"),
    "predict-speed": ("semcorr.bench.predict_speed:main",
                      "prediction speed of semcorr predict, per stage, idle and under load"),
}
#: ``semcorr bench TASK`` for every ``semcorr.tasks`` plugin: the task benchmark (success vs shots in PyBullet)
TASK_BENCH = "semcorr.bench.command:main"

TOP_HELP = """usage: semcorr <command> [options]

Semantic cross-pose correspondence from one or a few RGB-D demonstrations.

commands:
  fit        train a cross-pose model (LightningCLI; `semcorr fit --help`)
  validate   evaluate a model on the validation transforms (LightningCLI)
  test       evaluate a model on the test transforms (LightningCLI)
             (these three also take --run_dir DIR: the run folder for its config, checkpoints and logs;
             rerunning an interrupted `fit` into the same --run_dir resumes it)
  predict    predict interaction poses on novel scenes (`semcorr predict --help`)
  plugins    list and check the installed plugins (`semcorr plugins --help`)
  bench      run a benchmark (`semcorr bench --help`)
  sweep      run or resume an Optuna study of a sweep file, sweeps/*.yaml (`semcorr sweep --help`)
  demo       the one-shot Mug-Pour demo on the offline default backbone (`semcorr demo --help`)
  make-demos simulated demonstrations and novel scenes to try fit/predict on (`semcorr make-demos --help`)

--debug (anywhere) shows the traceback of an error; without it an error is one line and a non-zero exit.

`--plugin NAME` (fit/validate/test) selects the feature backbone, e.g. `semcorr fit --plugin dinov2_vits14
--config configs/fit.yaml`.
"""


def main(args: list[str] | None = None) -> int:
    import os

    from semcorr.errors import DEBUG_ENV, pop_debug_flag, run_command

    if args is None:
        from semcorr.timing import note_command_line

        note_command_line()
    # idle OpenMP threads sleep instead of spinning (read when torch loads, so before any command imports
    # it): with spinning, two busy processes on few cores slow each other down many times over (docs/prediction-speed.md)
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    debug, argv = pop_debug_flag(list(sys.argv[1:] if args is None else args))
    if debug:
        os.environ[DEBUG_ENV] = "1"  # child processes (bench workers) inherit it
    if not argv or argv[0] in ("-h", "--help"):
        print(TOP_HELP, end="")
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        from semcorr import __version__

        print(f"semcorr {__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    if command in LIGHTNING_SUBCOMMANDS:
        return run_command(f"semcorr {command}", lambda: run_lightning(command, rest))
    handler = {"plugins": plugins_main, "bench": bench_main, "demo": demo_main, "predict": predict_main,
               "sweep": lambda rest: importlib.import_module("semcorr.sweep.cli").main(rest),
               "make-demos": lambda rest: importlib.import_module("semcorr.bench.make_demos").main(rest)}.get(command)
    if handler is None:
        import difflib

        known = [*LIGHTNING_SUBCOMMANDS, "predict", "plugins", "bench", "sweep", "demo", "make-demos"]
        close = difflib.get_close_matches(command, known, n=1)
        hint = f" Did you mean `semcorr {close[0]}`?" if close else ""
        print(f"semcorr: unknown command {command!r}.{hint} Commands: {', '.join(known)}.", file=sys.stderr)
        return 2
    rc = run_command(f"semcorr {command}", lambda: handler(rest))
    if args is None and command in FAST_EXIT_COMMANDS:
        # the command's files are written and renamed: skip the interpreter's teardown of torch and its
        # thread pools (about 0.9 s on 2 cores, a sixth of a prediction's wall time); nothing of this
        # command waits on an exit handler
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(rc)
    return rc


# ---------------------------------------------------------------------------- plugins
def _plugins_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="semcorr plugins", description="Installed semcorr plugins.")
    sub = parser.add_subparsers(dest="action", required=True)
    ls = sub.add_parser(
        "list", help="table of plugins per kind: the name(s) you type, the canonical name, distribution, object",
        description="Table of the installed plugins per kind: the name(s) you type (short aliases first), the "
        "canonical name, the distribution==version and the object. A name that two distributions register is "
        "shown for both, marked [conflict]. A table on a terminal, plain columns in a pipe (one line per plugin).",
    )
    ls.add_argument("--json", action="store_true",
                    help="print one JSON object instead of tables: per kind, rows with name (canonical), aliases, "
                    "object, distribution, version and conflicts (names another distribution registers too)")
    ls.add_argument("--kind", help="only this kind (backbones, roi_estimators, part_matchers, trackers, models, tasks)")
    ls.add_argument("pattern", nargs="?", default="*", help="shell pattern on plugin names (default: all)")
    ck = sub.add_parser("check", help="run the contract test suite on plugins")
    ck.add_argument("--kind", help="only this kind")
    ck.add_argument("names", nargs="*", help="plugin names or patterns (default: every plugin)")
    return parser


def plugins_main(args: list[str]) -> int:
    ns = _plugins_parser().parse_args(args)
    from fnmatch import fnmatchcase

    from semcorr.registry import KINDS, PluginError, get_kind

    try:
        kinds = [get_kind(ns.kind)] if ns.kind else list(KINDS.values())
        if ns.action == "list":
            listing = {
                k.kind: [
                    {
                        "name": s.name,
                        "aliases": list(s.aliases),
                        "object": s.value,
                        "distribution": s.distribution,
                        "version": s.version,
                        "conflicts": list(s.conflicts),
                    }
                    for s in k.specs(include_unselectable=True)
                    if any(fnmatchcase(n, ns.pattern) for n in (s.name, *s.aliases, *s.conflicts))
                ]
                for k in kinds
            }
            if ns.pattern != "*":
                listing = {kind: rows for kind, rows in listing.items() if rows}
            if ns.json:
                print(json.dumps(listing, indent=2))
            else:
                _print_plugin_tables(listing)
            return 0
        return _check_plugins(kinds, ns.names or ["*"])
    except PluginError as exc:
        exc.exit_code = 1  # `semcorr plugins` exits 1 on registry errors, as on failed checks
        raise


def _plugin_cells(rows: list[dict[str, Any]]) -> tuple[list[tuple[str, str, str, str]], list[str]]:
    """Table cells (name(s) a user types, canonical, distribution, object), sorted, and the conflict notes."""
    cells = []
    owners: dict[str, list[str]] = {}
    for row in rows:
        dist = f"{row['distribution']}=={row['version']}" if row["version"] else row["distribution"]
        selectable = row["name"] not in row["conflicts"]
        typed = [*row["aliases"], *(f"{name}[conflict]" for name in row["conflicts"])] or [row["name"]]
        cells.append((",".join(typed), row["name"] if selectable else "-", dist, row["object"]))
        for name in row["conflicts"]:
            owners.setdefault(name, []).append(f"{dist} ({row['object']})")
    cells.sort()
    if not rows:
        cells.append(("(none installed)", "", "", ""))
    notes = [
        f"{name}[conflict]: registered by {' and '.join(by)}; selecting {name!r} fails until one of them is "
        "uninstalled or renames it"
        for name, by in owners.items()
    ]
    return cells, notes


def _print_plugin_tables(listing: dict[str, list[dict[str, Any]]]) -> None:
    """One table per kind, one line per plugin: the name(s) a user types first, then the canonical name,
    the distribution and the object. Nothing is wrapped or cut: rich tables on a terminal wide enough for
    all of them, otherwise (a pipe, a file, a narrow terminal) plain aligned columns."""
    columns = ("name", "canonical", "distribution", "object")
    tables = {kind: _plugin_cells(rows) for kind, rows in listing.items()}
    if sys.stdout.isatty():
        from rich import box
        from rich.console import Console
        from rich.table import Table

        console = Console()
        rendered = []
        for kind, (cells, notes) in tables.items():
            table = Table(title=f"semcorr.{kind}", title_justify="left", box=box.SIMPLE_HEAD)
            for col in columns:
                table.add_column(col, no_wrap=True, overflow="ignore")
            for cell in cells:
                table.add_row(*cell)
            rendered.append((table, notes))
        wide = console.options.update_width(1 << 16)
        if all(console.measure(table, options=wide).maximum <= console.width for table, _ in rendered):
            for table, notes in rendered:
                console.print(table)
                for note in notes:
                    console.print(note, soft_wrap=True, highlight=False, markup=False)
            return
    for kind, (cells, notes) in tables.items():
        widths = [max(len(col), *(len(c[i]) for c in cells)) for i, col in enumerate(columns)]
        print(f"semcorr.{kind}")
        for line in (columns, *cells):
            print("  ".join(text.ljust(width) for text, width in zip(line, widths)).rstrip())
        for note in notes:
            print(note)
        print()


def _check_plugins(kinds: list[Any], patterns: list[str]) -> int:
    failures = 0
    checked = 0
    for kind in kinds:
        names = sorted({n for p in patterns for n in (*kind.list(p), *kind.conflicts(p))})
        for name in names:
            checked += 1
            t0 = time.perf_counter()
            try:
                kind.check(name)
            except Exception as exc:  # report every failure (contract, conflict, import, bug), keep going
                failures += 1
                message = " ".join(str(exc).split())  # one line per plugin
                print(f"FAIL {kind.kind}/{name}: {type(exc).__name__}: {message}")
            else:
                print(f"ok   {kind.kind}/{name} ({time.perf_counter() - t0:.1f} s)")
    if checked == 0:
        print(f"no plugin matches {' '.join(patterns)!r}", file=sys.stderr)
        return 1
    print(f"{checked - failures} passed, {failures} failed")
    return 1 if failures else 0


# ---------------------------------------------------------------------------- bench
def _task_help(name: str) -> str:
    """One line on task ``name`` for ``semcorr bench --help`` (its ``summary``)."""
    from semcorr.registry import TASKS

    try:
        return TASKS.load(name).summary or "task benchmark"
    except Exception as exc:  # a broken task plugin is listed, not fatal to the help
        return f"(cannot be loaded: {exc})"


def bench_main(args: list[str]) -> int:
    from semcorr.registry import TASKS

    tasks = [t for t in TASKS.list() if t not in BENCHMARKS]
    if not args or args[0] in ("-h", "--help"):
        lines = [f"  {name:<14} {help_}" for name, (_, help_) in BENCHMARKS.items()]
        lines += [f"  {name:<14} {_task_help(name)}" for name in tasks]
        print("usage: semcorr bench NAME [options]\n\nbenchmarks (the tasks are the `semcorr.tasks` plugins, "
              "`semcorr plugins list --kind tasks`):\n" + "\n".join(lines))
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name in BENCHMARKS:
        module, _, func = BENCHMARKS[name][0].partition(":")
        return int(getattr(importlib.import_module(module), func)(rest) or 0)
    if name in TASKS.names(include_aliases=True):
        module, _, func = TASK_BENCH.partition(":")
        return int(getattr(importlib.import_module(module), func)(rest, task=TASKS.canonical(name)) or 0)
    print(f"semcorr bench: unknown benchmark {name!r}; available: {', '.join([*BENCHMARKS, *tasks])}",
          file=sys.stderr)
    return 2


def predict_main(args: list[str]) -> int:
    from semcorr.predict import main as predict_entry

    return predict_entry(args)


def demo_main(args: list[str]) -> int:
    from semcorr.bench.oneshot import main as oneshot_main

    return oneshot_main(args)


# ---------------------------------------------------------------------------- lightning
def expand_plugin_shorthand(args: list[str]) -> list[str]:
    """``--plugin NAME`` / ``--plugin=NAME`` (anywhere; the last one counts) → ``--data.backbone=NAME`` after
    every other argument, so it wins over any ``--config`` file."""
    from semcorr.lightning_args import pop_option

    plugin, rest = pop_option(args, "--plugin", "dinov2_vits14")
    return rest if plugin is None else [*rest, f"--data.backbone={plugin}"]


def default_run_dir(command: str) -> str:
    """A new folder ``runs/<command>-<YYYYmmdd-HHMMSS>`` (``-2``, ``-3``, … when that one exists)."""
    from semcorr.run_folder import unique_run_dir

    return str(unique_run_dir(Path("runs") / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}"))


def pop_run_dir(args: list[str], command: str) -> tuple[str, list[str]]:
    """Take ``--run_dir DIR`` / ``--run_dir=DIR`` out of ``args`` wherever it stands (default: a new timestamped
    folder, :func:`default_run_dir`)."""
    from semcorr.lightning_args import pop_option

    run_dir, rest = pop_option(args, "--run_dir", "runs/my-run")
    return run_dir or default_run_dir(command), rest


def run_lightning(command: str, args: list[str]) -> int:
    """``semcorr fit|validate|test``: semcorr's own options (``--plugin``, ``--run_dir``) are taken out wherever they
    stand and win over any ``--config``; Lightning's ``--trainer.max_steps`` means ``--data.steps``."""
    import os

    from semcorr.lightning_args import map_lightning_spellings, pop_option
    from semcorr.paths import cache_root

    plugin, rest = pop_option(args, "--plugin", "dinov2_vits14")
    given, rest = pop_option(rest, "--run_dir", "runs/my-run")
    rest = map_lightning_spellings(rest)
    run_dir = given or default_run_dir(command)
    # lightning imports torchmetrics, which imports matplotlib: keep its font cache out of ~/.cache and ~/.config
    mpl_set = "MPLCONFIGDIR" not in os.environ
    if mpl_set:
        os.environ["MPLCONFIGDIR"] = str(cache_root() / "matplotlib")
    try:
        from semcorr.lightning_cli import run

        return run(command, rest, run_dir=run_dir, plugin=plugin, run_dir_given=given is not None)
    finally:
        if mpl_set:
            os.environ.pop("MPLCONFIGDIR", None)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
