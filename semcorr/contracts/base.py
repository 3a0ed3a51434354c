"""What every plugin contract shares."""

from __future__ import annotations

from typing import Any, ClassVar


class Contract:
    """Mixin for plugin contracts.

    ``check_instance`` lists the ways an instance breaks the contract (empty list = fine); the registry
    calls it on every created plugin. ``contract_test_kwargs`` are the keyword arguments the contract test
    suite (:mod:`semcorr.testing`) passes to build a small, fast instance; plugins override it when their
    defaults are heavy.
    """

    #: Human-readable kind name used in error messages ("backbone", "model", ...).
    kind: ClassVar[str] = "plugin"

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {}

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
