"""Every installed plugin of every kind passes its kind's contract suite (new plugins are picked up
automatically), and the backbone suite catches what it promises to: features that change between two
instances built alike, and settings that change the features but not ``config()`` (the feature-cache key)."""

import pytest
import torch

import registry_fixtures as fx
from semcorr.registry import BACKBONES, register
from semcorr.testing import check_plugin, plugin_params
from semcorr.testing.backbones import check_backbone, config_variants


@pytest.mark.parametrize("kind,name", plugin_params())
def test_plugin_meets_its_contract(kind, name):
    check_plugin(kind, name)


def check_built(cls, **kwargs):
    check_backbone(cls(**kwargs), factory=cls, kwargs=kwargs)


def test_a_backbone_whose_config_records_every_setting_passes():
    check_built(fx.GainBackbone)
    check_built(fx.PoolBackbone)


def test_a_setting_that_changes_features_but_not_config_fails_and_says_what_to_add():
    with pytest.raises(AssertionError) as err:
        check_built(fx.ForgetfulGainBackbone)
    message = str(err.value)
    assert "built with gain=2.0 instead of gain=1.0, it gives different features but the same config()" in message
    assert "Add 'gain' to config()" in message and '"gain": self.gain' in message


def test_declared_variants_cover_settings_the_suite_cannot_guess():
    assert [v.label for v in config_variants(fx.PoolBackbone)] == ["pool='max'"]  # a flag is never guessed
    with pytest.raises(AssertionError, match=r"built with pool='max' instead of pool='avg'.*Add 'pool' to config\(\)"):
        check_built(fx.ForgetfulPoolBackbone, record_pool=False)


def test_a_declared_variant_that_does_not_build_fails():
    with pytest.raises(AssertionError, match=r"contract_variants\(\) entry .*no_such_argument.*TypeError"):
        check_built(fx.BadVariantBackbone)


def test_two_instances_built_alike_must_give_the_same_features():
    torch.manual_seed(0)
    with pytest.raises(AssertionError, match="two instances built with the same arguments .* give different features"):
        check_built(fx.UnseededBackbone)


def test_two_instances_built_alike_must_have_the_same_config():
    with pytest.raises(AssertionError, match=r"report different config\(\).*no object ids"):
        check_built(fx.RestlessConfigBackbone)


def test_without_its_factory_only_the_instance_is_checked():
    check_backbone(fx.ForgetfulGainBackbone())  # nothing to build variants from


def test_numeric_arguments_are_varied_automatically():
    tiny = BACKBONES.load("tiny_test")
    variants = {v.label: v.candidates for v in config_variants(tiny, tiny.contract_test_kwargs())}
    assert variants == {"feature_dim": ({"feature_dim": 17}, {"feature_dim": 15}),
                        "patch_size": ({"patch_size": 9}, {"patch_size": 7}),
                        "stride": ({"stride": 9}, {"stride": 7}), "seed": ({"seed": 1}, {"seed": -1})}
    assert [v.candidates for v in config_variants(fx.GainBackbone)] == [({"gain": 2.0}, {"gain": 0.5})]


def test_the_built_in_test_backbone_fails_once_its_seed_leaves_config():
    tiny = BACKBONES.load("tiny_test")

    class SeedlessTiny(tiny):
        def config(self):
            return {k: v for k, v in super().config().items() if k != "seed"}

    with pytest.raises(AssertionError, match=r"built with seed=1 instead of seed=0.*Add 'seed' to config\(\)"):
        check_built(SeedlessTiny)


def test_plugins_check_builds_the_variants_of_a_registered_plugin():
    register("backbones", "forgetful_gain.test")(fx.ForgetfulGainBackbone)
    try:
        with pytest.raises(AssertionError, match=r"'forgetful_gain.test' fails the contract suite: .*Add 'gain'"):
            check_plugin("backbones", "forgetful_gain.test")
    finally:
        BACKBONES.unregister("forgetful_gain.test")
    assert "forgetful_gain.test" not in BACKBONES.names()


@pytest.mark.slow
def test_the_default_backbone_fails_once_its_layer_leaves_config():
    """The real DINOv2 weights: the layer changes the features, so config() must name it."""
    dinov2 = BACKBONES.load("dinov2_vits14")

    class Layerless(dinov2):
        def config(self):
            return {k: v for k, v in super().config().items() if k != "layer"}

    with pytest.raises(AssertionError, match=r"built with layer=9 instead of layer=8.*Add 'layer' to config\(\)"):
        check_built(Layerless)
