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

#: ``semcorr bench NAME`` → ``module:function`` taking ``argv`` and returning an exit code
BENCHMARKS: dict[str, tuple[str, str]] = {
    "train-speed": ("semcorr.bench.train_speed:main", "training speed of the cross-pose models (ms/step)"),
    "mug-pour": ("semcorr.bench.mug:main_pour", "Mug-Pour benchmark in PyBullet (paper Fig. 5): success vs shots"),
    "mug-rack": ("semcorr.bench.mug:main_rack", "Mug-Rack benchmark in PyBullet (paper section V-A)"),
}

TOP_HELP = """usage: semcorr <command> [options]

Semantic cross-pose correspondence from one or a few RGB-D demonstrations.

commands:
  fit        train a cross-pose model (LightningCLI; `semcorr fit --help`)
  validate   evaluate a model on the validation transforms (LightningCLI)
  test       evaluate a model on the test transforms (LightningCLI)
             (these three also take --run_dir DIR: where the run's config, checkpoints and logs go)
  predict    predict interaction poses on novel scenes (`semcorr predict --help`)
  plugins    list and check the installed plugins (`semcorr plugins --help`)
  bench      run a benchmark (`semcorr bench --help`)
  demo       the one-shot Mug-Pour demo on the offline default backbone (`semcorr demo --help`)

`--plugin NAME` (fit/validate/test) selects the feature backbone, e.g. `semcorr fit --plugin dinov2_vits14
--config configs/fit.yaml`.
"""


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if args is None else args)
    if not argv or argv[0] in ("-h", "--help"):
        print(TOP_HELP, end="")
        return 0 if argv else 2
    if argv[0] in ("-V", "--version"):
        from semcorr import __version__

        print(f"semcorr {__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    if command in LIGHTNING_SUBCOMMANDS:
        return run_lightning(command, rest)
    handler = {"plugins": plugins_main, "bench": bench_main, "demo": demo_main, "predict": predict_main}.get(command)
    if handler is None:
        import difflib

        known = [*LIGHTNING_SUBCOMMANDS, "predict", "plugins", "bench", "demo"]
        close = difflib.get_close_matches(command, known, n=1)
        hint = f" Did you mean `semcorr {close[0]}`?" if close else ""
        print(f"semcorr: unknown command {command!r}.{hint} Commands: {', '.join(known)}.", file=sys.stderr)
        return 2
    return handler(rest)


# ---------------------------------------------------------------------------- plugins
def _plugins_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="semcorr plugins", description="Installed semcorr plugins.")
    sub = parser.add_subparsers(dest="action", required=True)
    ls = sub.add_parser("list", help="table of plugins per kind: name → object → distribution==version")
    ls.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    ls.add_argument("--kind", help="only this kind (backbones, roi_estimators, part_matchers, trackers, models)")
    ls.add_argument("pattern", nargs="?", default="*", help="shell pattern on plugin names (default: all)")
    ck = sub.add_parser("check", help="run the contract test suite on plugins")
    ck.add_argument("--kind", help="only this kind")
    ck.add_argument("names", nargs="*", help="plugin names or patterns (default: every plugin)")
    return parser


def plugins_main(args: list[str]) -> int:
    ns = _plugins_parser().parse_args(args)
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
                    }
                    for s in k.specs()
                    if s.name in k.list(ns.pattern)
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
        print(f"semcorr plugins: {exc}", file=sys.stderr)
        return 1


def _print_plugin_tables(listing: dict[str, list[dict[str, Any]]]) -> None:
    from rich.console import Console
    from rich.table import Table

    console = Console()
    for kind, rows in listing.items():
        table = Table(title=f"semcorr.{kind}", title_justify="left")
        for col in ("name", "aliases", "object", "distribution"):
            table.add_column(col, overflow="fold")
        for row in rows:
            dist = f"{row['distribution']}=={row['version']}" if row["version"] else row["distribution"]
            table.add_row(row["name"], ", ".join(row["aliases"]), row["object"], dist)
        if not rows:
            table.add_row("(none installed)", "", "", "")
        console.print(table)


def _check_plugins(kinds: list[Any], patterns: list[str]) -> int:
    from semcorr.registry import PluginError

    failures = 0
    checked = 0
    for kind in kinds:
        names = sorted({n for p in patterns for n in kind.list(p)})
        for name in names:
            checked += 1
            t0 = time.perf_counter()
            try:
                kind.check(name)
            except (AssertionError, PluginError, Exception) as exc:  # report every failure, keep going
                failures += 1
                print(f"FAIL {kind.kind}/{name}: {type(exc).__name__}: {exc}")
            else:
                print(f"ok   {kind.kind}/{name} ({time.perf_counter() - t0:.1f} s)")
    if checked == 0:
        print(f"no plugin matches {' '.join(patterns)!r}", file=sys.stderr)
        return 1
    print(f"{checked - failures} passed, {failures} failed")
    return 1 if failures else 0


# ---------------------------------------------------------------------------- bench
def bench_main(args: list[str]) -> int:
    if not args or args[0] in ("-h", "--help"):
        lines = [f"  {name:<14} {help_}" for name, (_, help_) in BENCHMARKS.items()]
        print("usage: semcorr bench NAME [options]\n\nbenchmarks:\n" + "\n".join(lines))
        return 0 if args else 2
    name, rest = args[0], args[1:]
    if name not in BENCHMARKS:
        print(f"semcorr bench: unknown benchmark {name!r}; available: {', '.join(BENCHMARKS)}", file=sys.stderr)
        return 2
    module, _, func = BENCHMARKS[name][0].partition(":")
    return int(getattr(importlib.import_module(module), func)(rest) or 0)


def predict_main(args: list[str]) -> int:
    from semcorr.predict import main as predict_entry

    return predict_entry(args)


def demo_main(args: list[str]) -> int:
    from semcorr.bench.oneshot import main as oneshot_main

    return oneshot_main(args)


# ---------------------------------------------------------------------------- lightning
def expand_plugin_shorthand(args: list[str]) -> list[str]:
    """``--plugin NAME`` / ``--plugin=NAME`` → ``--data.backbone=NAME``."""
    out: list[str] = []
    it = iter(range(len(args)))
    for i in it:
        arg = args[i]
        if arg == "--plugin":
            if i + 1 >= len(args):
                raise SystemExit("semcorr: --plugin needs a backbone name, e.g. --plugin dinov2_vits14")
            out.append(f"--data.backbone={args[i + 1]}")
            next(it, None)
        elif arg.startswith("--plugin="):
            out.append(f"--data.backbone={arg.split('=', 1)[1]}")
        else:
            out.append(arg)
    return out


def default_run_dir(command: str) -> str:
    return str(Path("runs") / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}")


def pop_run_dir(args: list[str], command: str) -> tuple[str, list[str]]:
    """Take ``--run_dir DIR`` / ``--run_dir=DIR`` out of ``args`` (default: a new timestamped folder)."""
    rest: list[str] = []
    run_dir = None
    i = 0
    while i < len(args):
        if args[i] == "--run_dir" and i + 1 < len(args):
            run_dir, i = args[i + 1], i + 2
            continue
        if args[i].startswith("--run_dir="):
            run_dir = args[i].split("=", 1)[1]
        else:
            rest.append(args[i])
        i += 1
    return run_dir or default_run_dir(command), rest


def run_lightning(command: str, args: list[str]) -> int:
    from semcorr.lightning_cli import SemcorrLightningCLI

    run_dir, rest = pop_run_dir(args, command)
    SemcorrLightningCLI(args=[command, *expand_plugin_shorthand(rest)], run_dir=run_dir)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
