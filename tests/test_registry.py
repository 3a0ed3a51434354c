"""Registry behaviour on faked entry points: aliases, duplicates, conflicts, broken and unknown plugins.

(The same with real distributions on ``sys.path``: ``tests/test_plugins_cli.py``.)"""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass

import pytest

from semcorr.contracts import Backbone
from semcorr.errors import SemcorrError
from semcorr.registry import (
    PluginConflictError,
    PluginContractError,
    PluginKind,
    PluginLoadError,
    UnknownPluginError,
)


@dataclass
class FakeDist:
    name: str
    version: str


@dataclass
class FakeEntryPoint:
    name: str
    value: str
    dist: FakeDist
    group: str = "semcorr.backbones"

    def load(self):
        import importlib

        module, _, attr = self.value.partition(":")
        return getattr(importlib.import_module(module), attr)


OURS = FakeDist("semcorr", "0.1.0")
THEIRS = FakeDist("acme-vision", "2.3.1")
GOOD = "registry_fixtures:GoodBackbone"


def kind_with(*eps: FakeEntryPoint) -> PluginKind:
    calls = []

    def source(group):
        calls.append(group)
        return list(eps)

    kind = PluginKind("backbones", Backbone, "semcorr.testing.backbones:check_backbone", source=source)
    kind.calls = calls
    return kind


def test_aliases_share_one_plugin_and_dotted_name_is_canonical():
    kind = kind_with(FakeEntryPoint("good", GOOD, OURS), FakeEntryPoint("good_net.v1", GOOD, OURS))
    assert kind.names() == ["good_net.v1"]
    assert kind.spec("good").aliases == ("good",)
    assert kind.canonical("good") == "good_net.v1"
    assert isinstance(kind.create("good"), registry_fixtures().GoodBackbone)


def test_discovery_runs_once():
    kind = kind_with(FakeEntryPoint("good", GOOD, OURS))
    kind.names()
    kind.list("g*")
    kind.create("good")
    assert kind.calls == ["semcorr.backbones"]


def test_exact_duplicates_from_editable_installs_are_dropped():
    kind = kind_with(FakeEntryPoint("good", GOOD, OURS), FakeEntryPoint("good", GOOD, OURS))
    assert kind.names(include_aliases=True) == ["good"]


def conflict_warnings(caplog, name):
    return [r.getMessage() for r in caplog.records
            if r.levelno == logging.WARNING and r.name == "semcorr.registry" and repr(name) in r.getMessage()]


def test_a_name_two_distributions_register_fails_only_when_selected(caplog):
    kind = kind_with(
        FakeEntryPoint("good_net.v1", GOOD, OURS), FakeEntryPoint("good", GOOD, OURS),
        FakeEntryPoint("good", "registry_fixtures:OtherBackbone", THEIRS),
        FakeEntryPoint("other", "registry_fixtures:OtherBackbone", OURS),
    )
    with caplog.at_level(logging.WARNING, logger="semcorr.registry"):
        # the rest of the kind works: other plugins, and the conflicting plugin's other name
        assert type(kind.create("other")).__name__ == "OtherBackbone"
        assert type(kind.create("good_net.v1")).__name__ == "GoodBackbone"
        assert kind.names(include_aliases=True) == ["good_net.v1", "other"]
        assert kind.list("good*") == ["good_net.v1"]
        assert [s.provider for s in kind.conflicts()["good"]] == ["semcorr==0.1.0", "acme-vision==2.3.1"]
        with pytest.raises(PluginConflictError) as err:
            kind.create("good")
    message = str(err.value)
    assert "semcorr==0.1.0 (entry point good = registry_fixtures:GoodBackbone)" in message
    assert "acme-vision==2.3.1 (entry point good = registry_fixtures:OtherBackbone)" in message
    assert "`pip uninstall acme-vision`" in message and "rename the entry point" in message
    assert "semcorr==0.1.0's as 'good_net.v1'" in message  # what still works
    assert isinstance(err.value, SemcorrError)
    warnings = conflict_warnings(caplog, "good")
    assert len(warnings) == 1 and "\n" not in warnings[0]
    assert "semcorr==0.1.0" in warnings[0] and "acme-vision==2.3.1" in warnings[0]


def test_a_conflict_warns_once_per_process(caplog):
    eps = (FakeEntryPoint("twice_claimed", GOOD, OURS), FakeEntryPoint("twice_claimed", GOOD, THEIRS))
    with caplog.at_level(logging.WARNING, logger="semcorr.registry"):
        for _ in range(2):
            kind = kind_with(*eps)  # a fresh kind discovers again
            assert kind.names() == []
            kind.refresh()
            kind.list()
    assert len(conflict_warnings(caplog, "twice_claimed")) == 1


def test_a_plugin_whose_every_name_conflicts_is_listed_but_not_selectable():
    kind = kind_with(FakeEntryPoint("dup", GOOD, OURS), FakeEntryPoint("dup", "registry_fixtures:OtherBackbone", THEIRS))
    assert kind.specs() == []
    listed = kind.specs(include_unselectable=True)
    assert [(s.name, s.provider, s.conflicts, s.selectable) for s in listed] == [
        ("dup", "acme-vision==2.3.1", ("dup",), False), ("dup", "semcorr==0.1.0", ("dup",), False)]
    with pytest.raises(PluginConflictError, match="'dup' is registered by 2 distributions"):
        kind.check("dup")
    with pytest.raises(UnknownPluginError, match="Did you mean: dup"):
        kind.create("dupe")


def test_broken_unselected_plugin_is_one_warning_and_does_not_block_others(caplog):
    kind = kind_with(FakeEntryPoint("good", GOOD, OURS), FakeEntryPoint("broken", "no_such_module_xyz:Thing", THEIRS))
    assert isinstance(kind.create("good"), Backbone)  # selecting another plugin never imports the broken one
    with caplog.at_level(logging.WARNING, logger="semcorr.registry"):
        loaded = kind.load_all()
        assert kind.load_all().keys() == loaded.keys()  # warned once per process, not on every call
    assert list(loaded) == ["good"]
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "broken" in warnings[0].getMessage()
    assert "\n" not in warnings[0].getMessage()


def test_selected_broken_plugin_reraises_with_its_name():
    kind = kind_with(FakeEntryPoint("broken", "no_such_module_xyz:Thing", THEIRS))
    with pytest.raises(PluginLoadError, match=r"'broken'.*acme-vision==2\.3\.1.*ModuleNotFoundError") as err:
        kind.create("broken")
    assert isinstance(err.value.__cause__, ModuleNotFoundError)


def test_unknown_name_lists_close_matches_and_all_names():
    kind = kind_with(
        FakeEntryPoint("dino_vits8", GOOD, OURS),
        FakeEntryPoint("vit_small_patch8_224.dino", GOOD, OURS),
        FakeEntryPoint("other", "registry_fixtures:OtherBackbone", OURS),
    )
    with pytest.raises(UnknownPluginError) as err:
        kind.create("dino_vit8")
    message = str(err.value)
    assert "Did you mean: dino_vits8" in message
    assert "Available: dino_vits8, other, vit_small_patch8_224.dino" in message


def test_class_that_is_not_a_subclass_of_the_contract_is_rejected():
    kind = kind_with(FakeEntryPoint("nope", "registry_fixtures:NotABackbone", THEIRS))
    with pytest.raises(PluginContractError, match=r"'nope'.*must subclass semcorr\.contracts\.backbone\.Backbone"):
        kind.create("nope")


def test_factory_returning_the_wrong_type_is_rejected():
    kind = kind_with(FakeEntryPoint("fac", "registry_fixtures:factory_of_wrong_type", THEIRS))
    with pytest.raises(PluginContractError, match="built a NotABackbone"):
        kind.create("fac")


def test_instance_breaking_a_rule_names_plugin_and_rule():
    kind = kind_with(FakeEntryPoint("zero", "registry_fixtures:ZeroDimBackbone", THEIRS))
    with pytest.raises(PluginContractError, match=r"'zero'.*feature_dim must be a positive int, got 0"):
        kind.create("zero")


def test_list_matches_patterns_on_names_and_aliases():
    kind = kind_with(
        FakeEntryPoint("dino_vits8", GOOD, OURS),
        FakeEntryPoint("vit_small_patch8_224.dino", GOOD, OURS),
        FakeEntryPoint("other", "registry_fixtures:OtherBackbone", OURS),
    )
    assert kind.list() == ["other", "vit_small_patch8_224.dino"]
    assert kind.list("dino*") == ["vit_small_patch8_224.dino"]
    assert kind.list("*.dino") == ["vit_small_patch8_224.dino"]
    assert kind.list("zzz*") == []


def test_in_process_registration_and_its_conflicts():
    kind = kind_with(FakeEntryPoint("good", GOOD, OURS))
    kind.register("local_net", registry_fixtures().OtherBackbone, aliases=["ln"])
    assert kind.names() == ["good", "local_net"]
    assert type(kind.create("ln")).__name__ == "OtherBackbone"
    with pytest.raises(PluginConflictError, match="'good'.*semcorr==0.1.0"):
        kind.register("good", registry_fixtures().OtherBackbone)
    kind.unregister("local_net")
    assert kind.names(include_aliases=True) == ["good"]


def test_a_distribution_installed_later_that_takes_an_in_process_name_makes_it_a_conflict():
    installed = [FakeEntryPoint("good", GOOD, OURS)]
    kind = PluginKind("backbones", Backbone, "semcorr.testing.backbones:check_backbone", source=lambda g: installed)
    kind.register("mine_later", registry_fixtures().OtherBackbone)
    installed.append(FakeEntryPoint("mine_later", GOOD, THEIRS))
    kind.refresh()
    assert kind.names() == ["good"]
    with pytest.raises(PluginConflictError) as err:
        kind.create("mine_later")
    message = str(err.value)
    assert "this process (register('mine_later') of registry_fixtures:OtherBackbone)" in message
    assert "acme-vision==2.3.1 (entry point mine_later = registry_fixtures:GoodBackbone)" in message
    assert "register the in-process one under another name" in message


def test_created_instance_knows_its_plugin_name():
    kind = kind_with(FakeEntryPoint("good", GOOD, OURS), FakeEntryPoint("good_net.v1", GOOD, OURS))
    assert kind.create("good").plugin_name == "good_net.v1"


def registry_fixtures():
    return sys.modules.get("registry_fixtures") or __import__("registry_fixtures")
