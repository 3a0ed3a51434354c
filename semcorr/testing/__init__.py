"""Reusable contract test suite for plugins — ours and third parties'.

In a plugin distribution's tests::

    import pytest
    from semcorr.testing import check_plugin, plugin_params

    @pytest.mark.parametrize("kind,name", plugin_params("backbones", "my_net*"))
    def test_contract(kind, name):
        check_plugin(kind, name)

or from the shell: ``semcorr plugins check --kind backbones my_net``. Each kind's behavioural checks
live in ``semcorr.testing.<kind>``; they raise ``AssertionError`` with the plugin's name on failure.
The backbone checks also build more instances from the plugin's factory: determinism across instances,
and ``config()`` coverage of the settings that change the features (see ``CONTRIBUTING.md``).
"""

from __future__ import annotations

from typing import Any


def plugin_params(kind: str | None = None, pattern: str = "*") -> list[tuple[str, str]]:
    """(kind, name) pairs of every registered plugin, for ``pytest.mark.parametrize``: the canonical names
    matching ``pattern``, and the names matching it that several distributions register (their test then
    fails with the :class:`~semcorr.registry.PluginConflictError`, which says how to fix it)."""
    from semcorr.registry import KINDS, get_kind

    kinds = [get_kind(kind)] if kind else list(KINDS.values())
    return [(k.kind, name) for k in kinds for name in sorted({*k.list(pattern), *k.conflicts(pattern)})]


def check_plugin(kind: str, name: str, **kwargs: Any) -> Any:
    """Build plugin ``name`` of ``kind`` with its ``contract_test_kwargs`` (updated by ``kwargs``) and
    run that kind's behavioural checks on it. Returns the instance."""
    from semcorr.registry import get_kind

    try:
        return get_kind(kind).check(name, **kwargs)
    except AssertionError as exc:
        raise AssertionError(f"{kind} plugin {name!r} fails the contract suite: {exc}") from exc
