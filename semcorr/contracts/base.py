"""What every plugin contract shares."""

from __future__ import annotations

from typing import Any, ClassVar


class Contract:
    """Mixin for plugin contracts.

    ``check_instance`` lists the ways an instance breaks the contract (empty list = fine); the registry
    calls it on every created plugin. ``contract_test_kwargs`` are the keyword arguments the contract test
    suite (:mod:`semcorr.testing`) passes to build a small, fast instance; plugins override it when their
    defaults are heavy. ``contract_variants`` lists other settings the suite builds to check that
    ``config()`` tells them apart.
    """

    #: Human-readable kind name used in error messages ("backbone", "model", ...).
    kind: ClassVar[str] = "plugin"

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {}

    @classmethod
    def contract_variants(cls) -> list[dict[str, Any]]:
        """Other settings worth testing, each a dict of keyword arguments that replace some of
        ``contract_test_kwargs()`` (e.g. ``[{"facet": "key"}, {"pretrained": True}]``). Kinds whose suite
        checks ``config()`` coverage (backbones) build each one: if its output differs, its ``config()``
        must too. Numeric arguments are varied automatically; declare the others (strings, flags) here."""
        return []

    def check_instance(self) -> list[str]:
        return []

    def config(self) -> dict[str, Any]:
        """JSON-serialisable settings that identify this instance's behaviour (used in cache keys and
        checkpoints). Plugins with settings should override it."""
        return {}


def positive_int(value: Any, what: str) -> list[str]:
    """[] if ``value`` is a positive int, else a one-item list describing the problem."""
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        return [f"{what} must be a positive int, got {value!r}"]
    return []
