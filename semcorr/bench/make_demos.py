"""``semcorr make-demos TASK``: simulated demonstrations and novel scenes of a benchmark task (any registered
``semcorr.tasks`` plugin: mug-pour, mug-rack, bottle-pour, place-in-bowl, stack, organiser), in the format of
``docs/data-format.md`` (the one a user writes from an RGB-D camera), a few seconds each.

The objects and seeds are the benchmark's (``semcorr bench TASK``, with the task's default settings and pools: 5
objects per family; Mug-Rack: one rack with one peg at a fixed place): demonstration ``i`` is the pool's training
pair ``i`` (training-family objects, seed ``S + i``), recorded as a video of ``DemoConfig.n_frames`` frames from
the first pose to the oracle's interaction pose (:meth:`semcorr.contracts.task.Task.recording`); scene ``j`` is
its test pair ``j`` (seed ``S + 1000 + j``): with ``--family test`` (default) novel test-family objects, with
``--family train`` the training family's pairs in new poses and views. With ``--seed 0`` the first and last frames
of ``demo_000`` are those the benchmark trains on.

Output (``--out DIR``), written into a temporary folder beside ``DIR`` and renamed into place whole::

    DIR/demo_000/ … demo_<N-1>/     demonstrations (semcorr.demo/1: demo.json, frames/, masks/, poses_*.npy)
    DIR/scene_000/ … scene_<M-1>/   novel scenes (semcorr.scene/1: scene.json, color.png, depth.png, masks)
    DIR/make_demos.json             the settings, and per folder its objects and seed

Each folder's ``meta`` keeps what the simulator knows (the assets, the camera and object poses; a scene's
``T_world_from_a_goal`` is the oracle's interaction pose). An existing non-empty ``DIR`` is refused unless
``--overwrite``, which replaces only a folder this command wrote (one with ``make_demos.json``).
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

from semcorr.errors import InputError
from semcorr.paths import atomic_write_text

FAMILIES = ("train", "test")
SETTINGS = ("upright", "arbitrary")
#: objects per family in the pools, as in the benchmark (``semcorr.bench.methods.Profile.n_objects``)
N_OBJECTS = 5
#: the file that marks a folder written by this command (what ``--overwrite`` may replace)
MANIFEST = "make_demos.json"


def _check_task(name: str):
    """The class of the registered task ``name``; InputError naming the registered ones when there is none."""
    from semcorr.registry import TASKS

    if name not in TASKS.names(include_aliases=True):
        raise InputError(f"task {name!r}: not a registered task; expected one of {', '.join(TASKS.list())} "
                         "(`semcorr plugins list --kind tasks`)")
    return TASKS.load(name)


def _check_out(out: Path, overwrite: bool) -> None:
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder; give a new or empty folder")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        raise InputError(f"--out {out}: the folder exists and is not empty; give a new or empty folder, or add "
                         "--overwrite to replace what `semcorr make-demos` wrote there")
    if not (out / MANIFEST).is_file():
        raise InputError(f"--out {out}: --overwrite replaces only a folder written by `semcorr make-demos` (with "
                         f"{MANIFEST} in it), and this one has none; give a new or empty folder")


def _replace_folder(built: Path, out: Path) -> None:
    """Move the finished ``built`` folder to ``out``, replacing what is there (an empty folder, or an earlier
    output) only once the new one is whole."""
    if not out.exists():
        built.rename(out)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
    old.rmdir()
    out.rename(old)
    try:
        built.rename(out)
    except BaseException:
        old.rename(out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def make_demos(task: str, out: str | Path, demos: int = 1, scenes: int = 3, seed: int = 0, family: str = "test",
               setting: str = "upright", overwrite: bool = False) -> dict[str, Any]:
    """Write ``demos`` demonstrations and ``scenes`` novel scenes of ``task`` under ``out`` (see the module
    docstring); returns the manifest (also written to ``out/make_demos.json``). Raises :class:`InputError` for a
    bad setting or an ``out`` it must not replace."""
    if family not in FAMILIES:
        raise InputError(f"--family {family!r}: expected one of {', '.join(FAMILIES)}")
    if setting not in SETTINGS:
        raise InputError(f"--setting {setting!r}: expected one of {', '.join(SETTINGS)}")
    if demos < 1 or scenes < 0:
        raise InputError(f"--demos must be >= 1 and --scenes >= 0, got --demos {demos} --scenes {scenes}")
    out = Path(out)
    _check_task(task)
    from semcorr.registry import create_task

    plugin = create_task(task)  # its default settings, as `semcorr bench TASK` without the task's own flags
    _check_out(out, overwrite)
    from semcorr.sim.demos import write_records  # after the checks: a bad flag does not wait for the simulator
    t0 = time.perf_counter()
    train_pool = plugin.pairs("train", N_OBJECTS, max(demos, scenes if family == "train" else 0))
    test_pool = train_pool if family == "train" else plugin.pairs("test", N_OBJECTS, scenes)
    out.parent.mkdir(parents=True, exist_ok=True)
    built = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".partial", dir=out.parent))
    manifest: dict[str, Any] = {"format": "semcorr.make_demos/1", "task": task, "setting": setting, "seed": seed,
                                "scene_family": family, "demos": [], "scenes": []}
    try:
        for kind, count, pool, offset, make in (("demo", demos, train_pool, 0, plugin.recording),
                                                ("scene", scenes, test_pool, 1000, plugin.scene)):
            for i in range(count):
                a, b = pool[i % len(pool)]
                record = make(a, b, seed + offset + i, setting)
                name = f"{kind}_{i:03d}"
                write_records([replace(record, name=name)], built)
                entry = {"folder": name, "manipulator": a.name, "manipulandum": b.name, "seed": seed + offset + i,
                         "simulated": record.name}
                if kind == "demo":
                    entry["frames"] = len(record.frames)
                manifest[f"{kind}s"].append(entry)
        manifest["seconds"] = round(time.perf_counter() - t0, 1)
        atomic_write_text(built / MANIFEST, json.dumps(manifest, indent=1))
        _replace_folder(built, out)
    except BaseException:
        shutil.rmtree(built, ignore_errors=True)
        raise
    return manifest


def next_commands(out: Path, manifest: dict[str, Any]) -> list[str]:
    """The commands to try next on what :func:`make_demos` wrote: train on the first demonstration, predict
    on the scenes."""
    demo = out / manifest["demos"][0]["folder"]
    run = Path("runs") / f"fit-{out.resolve().name}"
    lines = [f"semcorr fit --config configs/fit-cpu.yaml --data.demos {shlex.quote(f'[{demo}]')} "
             f"--run_dir {shlex.quote(str(run))}"]
    if manifest["scenes"]:
        scenes = " ".join(shlex.quote(str(out / s["folder"])) for s in manifest["scenes"])
        lines.append(f"semcorr predict --ckpt {shlex.quote(str(run / 'checkpoints' / 'last.ckpt'))} "
                     f"--demo {shlex.quote(str(demo))} --scene {scenes} --out {shlex.quote(str(out / 'predictions'))}")
    return lines


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="semcorr make-demos",
        description="Simulated demonstrations and novel scenes of a benchmark task (the benchmark's objects and "
                    "seeds), in the format of docs/data-format.md, the one you write from an RGB-D camera; a few "
                    "seconds each.",
        epilog=f"Writes DIR/demo_000 …, DIR/scene_000 … and DIR/{MANIFEST}; then try the two commands it prints "
               "(semcorr fit on a demonstration, semcorr predict on the scenes).")
    parser.add_argument("task", metavar="TASK",
                        help="the benchmark task whose demonstrations and scenes to simulate: a registered task "
                             "(`semcorr plugins list --kind tasks`; built in: mug-pour, mug-rack, bottle-pour, "
                             "place-in-bowl, stack, organiser)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty; see --overwrite)")
    parser.add_argument("--demos", type=int, default=1, metavar="N",
                        help="demonstrations: the benchmark's training pairs 0..N-1 (default 1)")
    parser.add_argument("--scenes", type=int, default=3, metavar="M",
                        help="novel scenes: the benchmark's test pairs 0..M-1 (default 3; 0 = none)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="demonstration i has seed S+i, scene j seed S+1000+j (default 0: the benchmark's)")
    parser.add_argument("--family", choices=FAMILIES, default="test",
                        help="the scenes' objects: test (default; novel objects, as the benchmark tests) or train "
                             "(the demonstrations' family, in new poses and views)")
    parser.add_argument("--setting", choices=SETTINGS, default="upright",
                        help="initial pose of the manipulator: upright (random yaw; default) or arbitrary (any "
                             "rotation), as `semcorr bench TASK --setting`")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace DIR when it holds an earlier output of this command")
    return parser


def main(argv: list[str] | None = None) -> int:
    """``semcorr make-demos``; raises :class:`InputError` for bad settings (one line from ``semcorr.cli.main``)."""
    ns = _parser().parse_args(argv)
    out = Path(ns.out)
    manifest = make_demos(ns.task, out, demos=ns.demos, scenes=ns.scenes, seed=ns.seed, family=ns.family,
                          setting=ns.setting, overwrite=ns.overwrite)
    n_d, n_s = len(manifest["demos"]), len(manifest["scenes"])
    print(f"wrote {n_d} demonstration{'s' * (n_d != 1)} and {n_s} novel scene{'s' * (n_s != 1)} of {ns.task} "
          f"({ns.setting}) to {out} in {manifest['seconds']:.0f} s (docs/data-format.md):")
    verb = _check_task(ns.task).verb
    width = max(len(str(out / e["folder"])) for kind in ("demos", "scenes") for e in manifest[kind])
    for e in manifest["demos"]:
        print(f"  {str(out / e['folder']):<{width}}  demonstration, {e['frames']} frames: {e['manipulator']} {verb} "
              f"{e['manipulandum']} (seed {e['seed']})")
    for e in manifest["scenes"]:
        print(f"  {str(out / e['folder']):<{width}}  novel scene: manipulator {e['manipulator']}, manipulandum "
              f"{e['manipulandum']} (seed {e['seed']})")
    print("next:")
    for line in next_commands(out, manifest):
        print(f"  {line}")
    sys.stdout.flush()
    return 0
