"""Benchmark tasks as plugins (``semcorr.tasks``): the two mug tasks pass the task contract, the bench builds its
pools, demonstrations, scenes and verdicts from the task plugin, stored run keys of today still match, and
``semcorr bench TASK`` reaches any registered task."""

from __future__ import annotations

import pytest

from semcorr.cli import main
from semcorr.contracts.task import Task
from semcorr.registry import TASKS, create_task, list_tasks
from semcorr.testing import check_plugin
from semcorr.testing.tasks import check_task

#: run-key hashes of bench records written before tasks were plugins (computed at commit 2e7006f): the same
#: settings must keep finding those records and checkpoints
STORED_KEYS = {
    ("mug-pour", ()): {"semcorr": "f7276d08abca5601", "taxpose": "4a9d2b1ddbe66271", "semcorr-whole": "496ecc932d4bccea"},
    ("mug-pour", ("--pour-approach", "toward_manipulator")): {
        "semcorr": "ef20441b0f3463d9", "taxpose": "3407b97d4c283de1", "semcorr-whole": "bee7247e7e5df76f"},
    ("mug-pour", ("--profile", "smoke", "--test-objects", "training")): {
        "semcorr": "8c8f004013325dd5", "taxpose": "7e6cb05447c056e2", "semcorr-whole": "b2ef4ee2b966d54f"},
    ("mug-rack", ()): {"semcorr": "aeab77017cdc2bfe", "taxpose": "828af346068d97d5", "semcorr-whole": "12bc1cca9237557d"},
    ("mug-rack", ("--setting", "arbitrary", "--rack-placement", "random", "--racks", "2", "--rack-pegs", "0")): {
        "semcorr": "9dc3c5747e5aec7d", "taxpose": "18ee543523dfe238", "semcorr-whole": "4fa7c40754d7ea51"},
    ("mug-rack", ("--profile", "smoke")): {
        "semcorr": "fab681cc9c2ae671", "taxpose": "118d825856320cdb", "semcorr-whole": "e01d050c0b9ed906"},
}


def test_the_mug_tasks_are_registered():
    assert {"mug-pour", "mug-rack"} <= set(list_tasks())


@pytest.mark.parametrize("task,flags", list(STORED_KEYS))
def test_stored_run_keys_still_match(tmp_path, task, flags):
    from semcorr.bench.command import parse
    from semcorr.bench.config import key_hash

    cfg, _ = parse(task, ["--out", str(tmp_path), *flags])
    assert {m: key_hash(cfg.run_key(m)) for m in STORED_KEYS[task, flags]} == STORED_KEYS[task, flags]


def test_bench_settings_reach_the_task_plugin(tmp_path):
    from semcorr.bench.command import parse

    rack, _ = parse("mug-rack", ["--out", str(tmp_path), "--rack-placement", "random", "--racks", "2",
                                  "--rack-pegs", "3"])
    plugin = rack.task_plugin()
    assert (plugin.n_racks, plugin.rack_pegs, plugin.rack_placement) == (2, 3, "random")
    pour, _ = parse("mug-pour", ["--out", str(tmp_path), "--pour-approach", "toward_manipulator"])
    assert pour.task_plugin().config() == {"pour_approach": "toward_manipulator"}
    assert create_task("mug-pour").config() == {}
    for bad in ({"n_racks": 0}, {"rack_pegs": 0}, {"rack_placement": "floating"}):
        with pytest.raises(ValueError, match="MugRack"):
            create_task("mug-rack", **bad)


def test_the_workspace_pools_are_the_tasks(tmp_path):
    """The bench's pools are the task's pairs, in its order: Mug-Pour every ordered pair of the family's mugs,
    Mug-Rack each mug with the rack, repeated to the pool size."""
    from semcorr.bench.command import parse
    from semcorr.bench.workspace import Workspace

    cfg, _ = parse("mug-pour", ["--profile", "smoke", "--out", str(tmp_path)])
    ws = Workspace(cfg, tmp_path / "pour")
    names = [(a.name, b.name) for a, b in ws.train_pool]
    assert names == [("mug_train_s0_00", "mug_train_s0_00"), ("mug_train_s0_00", "mug_train_s0_01")]
    assert [(a.name, b.name) for a, b in ws.test_pool] == [("mug_test_s0_00", "mug_test_s0_00"),
                                                            ("mug_test_s0_00", "mug_test_s0_01")]
    rack_cfg, _ = parse("mug-rack", ["--profile", "smoke", "--out", str(tmp_path)])
    rack_ws = Workspace(rack_cfg, tmp_path / "rack")
    assert len({b.name for _, b in rack_ws.test_pool}) == 1 and len(rack_ws.test_pool) == rack_cfg.profile.n_test_pairs


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(list_tasks()))  # a new task plugin is tested here by itself
def test_task_contract(name):
    check_plugin("tasks", name)


@pytest.mark.slow
def test_the_task_contract_catches_a_task_that_always_succeeds():
    """A success check that passes any pose (here: a pose 0.4 m up in the air, upside down) is caught."""
    base = TASKS.load("mug-rack")

    class Lenient(base):
        def evaluate(self, scene, T_goal_from_observed):
            result = super().evaluate(scene, T_goal_from_observed)
            result.success = 1.0
            return result

    with pytest.raises(AssertionError, match=r"0.4 m up, upside down, scores 1.0"):
        check_task(Lenient())

    class SameFamilies(base):
        def pairs(self, family, n_objects, n_pairs):
            return super().pairs("train", n_objects, n_pairs)

    with pytest.raises(AssertionError, match="the train and test families are the same"):
        check_task(SameFamilies())


def test_bench_help_lists_the_tasks_and_unknown_names_are_clear(capsys):
    assert main(["bench", "--help"]) == 0
    out = capsys.readouterr().out
    assert "mug-pour       Mug-Pour in PyBullet" in out and "mug-rack       Mug-Rack in PyBullet" in out
    assert main(["bench", "mug-rak"]) == 2
    err = capsys.readouterr().err
    assert "unknown benchmark 'mug-rak'" in err and "mug-rack" in err


def test_a_registered_task_is_a_bench_command(tmp_path, capsys):
    """A task registered in-process (as an entry point would) is reachable as `semcorr bench NAME`: its
    parser runs with the task's name (here: --help)."""
    from semcorr.registry import register

    base = TASKS.load("mug-pour")
    register("tasks", "my-pour.test")(type("MyPour", (base,), {"summary": "my own pouring task"}))
    try:
        with pytest.raises(SystemExit) as exc:
            main(["bench", "my-pour.test", "--help"])
        assert exc.value.code == 0
        assert "usage: semcorr bench my-pour.test" in capsys.readouterr().out
        assert main(["bench", "--help"]) == 0
        assert "my-pour.test   my own pouring task" in capsys.readouterr().out
    finally:
        TASKS.unregister("my-pour.test")


class _Plain(TASKS.load("mug-pour")):
    """Mug-Pour's objects, flags and checks with none of its report hooks: what a new task gets from the bench
    alone."""

    success_noun = "balls moved"
    paper_note = ""
    describe = Task.describe
    prediction_details = Task.prediction_details
    training_details = Task.training_details
    diagnostics = Task.diagnostics
    diagnostics_table = Task.diagnostics_table


@pytest.mark.slow
def test_a_new_task_runs_the_whole_bench(tmp_path):
    """A task the bench has never heard of (registered in-process; the hooks left at their defaults) gets the
    bench's runs, records, report with its generic failure table, pictures, and its own flag."""
    import json

    from semcorr.registry import register

    register("tasks", "other-pour.test")(_Plain)
    out = tmp_path / "bench"
    try:
        assert main(["bench", "other-pour.test", "--profile", "smoke", "--shots", "1", "--seeds", "1",
                     "--methods", "semcorr-whole", "--yaws", "1", "--pour-approach", "toward_manipulator",
                     "--out", str(out)]) == 0
    finally:
        TASKS.unregister("other-pour.test")
    results = json.loads((out / "results.json").read_text())
    assert results["task"] == "other-pour.test" and results["oracle"]["mean"] > 0.9
    assert results["task_config"] == {"pour_approach": "toward_manipulator"}
    record = json.loads((out / "runs" / "semcorr-whole" / "shots1" / "seed0.json").read_text())
    assert record["config"]["task"] == "other-pour.test" and len(record["per_pair"]) == 2
    assert record["config"]["pour_approach"] == "toward_manipulator"
    assert "train_pour_fit" not in record and all("mouth_offset_mm" not in d for d in record["details"])
    md = (out / "results.md").read_text()
    assert "Per seed (% of balls moved;" in md and "| `semcorr-whole` | 1 | " in md
    assert "Collisions at the predicted poses" in md and "mouth offset" not in md and "Paper (" not in md
    assert set(results["diagnostics"]["semcorr-whole"]["1"]) == {
        "predictions", "collisions", "train_fit_median_rot_err_deg", "train_fit_median_trans_err_mm"}
    assert list((out / "pictures" / "semcorr-whole").glob("*.png"))


def test_the_task_flags_join_the_bench_and_are_checked():
    """A task's own flags appear in its bench's help under its name; the contract suite refuses a flag that
    is the bench's own, one with a default, and one that sets no init argument."""
    import argparse

    from semcorr.testing.tasks import check_task_flags

    for name in list_tasks():
        check_task_flags(TASKS.load(name))
    base = TASKS.load("mug-pour")
    cases = {"--steps": ("--steps", {}, "is a flag of the bench itself"),
             "default": ("--pour-approach", {"default": "toward_manipulator"}, "must default to None"),
             "dest": ("--pour-side", {}, "sets 'pour_side', which is not an init argument")}
    for flag, kwargs, message in cases.values():
        def add(cls, parser: argparse.ArgumentParser, flag=flag, kwargs=kwargs) -> None:
            parser.add_argument(flag, **{"default": None, **kwargs})

        broken = type("Broken", (base,), {"add_arguments": classmethod(add)})
        with pytest.raises(AssertionError, match=message):
            check_task_flags(broken)


def test_only_the_tasks_own_flags_become_its_options():
    """An init argument that shares its name with a bench flag (here `seeds`) is not taken from the bench's
    value: only the task's own flags (add_arguments) become its options."""
    import argparse

    base = TASKS.load("mug-pour")

    class WithSeeds(base):
        def __init__(self, pour_approach: str = "away_from_handle", seeds: int = 1) -> None:
            super().__init__(pour_approach)
            self.seeds = seeds

    assert WithSeeds.options_from_arguments(argparse.Namespace(seeds=5, pour_approach=None)) == {}
    given = argparse.Namespace(seeds=5, pour_approach="toward_manipulator")
    assert WithSeeds.options_from_arguments(given) == {"pour_approach": "toward_manipulator"}
