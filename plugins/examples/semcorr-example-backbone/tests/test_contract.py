"""Run semcorr's contract suite on this distribution's plugins."""

import pytest

from semcorr.testing import check_plugin, plugin_params


@pytest.mark.parametrize("kind,name", plugin_params("backbones", "colour_gradient*"))
def test_contract(kind, name):
    check_plugin(kind, name)
