"""Every installed plugin of every kind passes its kind's contract suite (new plugins are picked up
automatically)."""

import pytest

from semcorr.testing import check_plugin, plugin_params


@pytest.mark.parametrize("kind,name", plugin_params())
def test_plugin_meets_its_contract(kind, name):
    check_plugin(kind, name)
