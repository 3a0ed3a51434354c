"""Plugin registry: one :class:`PluginKind` per entry-point group.

Plugins are discovered once per kind from ``importlib.metadata.entry_points(group="semcorr.<kind>")``
and loaded lazily: only the plugin a caller selects is imported. Several entry-point names that point to
the same object in the same distribution are one plugin with aliases (the name containing a ``.`` — the
``arch.tag`` form — is the canonical one). In-process registration (:func:`register`) serves notebooks and
tests; it follows the same rules.

Errors are specific: an unknown name lists close matches and all names, two distributions claiming one
name is a :class:`PluginConflictError` naming both, a selected plugin that fails to import re-raises with
its name, and an instance that breaks its kind's contract raises :class:`PluginContractError`.
"""

from __future__ import annotations

import difflib
import fnmatch
import importlib
import importlib.metadata
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from semcorr.contracts import Backbone, CrossPoseModel, PartMatcher, RoIEstimator, Tracker
from semcorr.contracts.base import Contract

log = logging.getLogger(__name__)

LOCAL_DIST = "<in-process>"


class PluginError(Exception):
    """Base class of registry errors."""


class UnknownPluginError(PluginError, KeyError):
    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


class PluginConflictError(PluginError):
    pass


class PluginLoadError(PluginError, ImportError):
    pass


class PluginContractError(PluginError, TypeError):
    pass


@dataclass
class PluginSpec:
    """One discovered plugin: its names, where its object lives and which distribution provides it."""

    name: str
    value: str  # "module:attr"
    distribution: str
    version: str
    aliases: tuple[str, ...] = ()
    _entry_point: Any = field(default=None, repr=False, compare=False)
    _object: Any = field(default=None, repr=False, compare=False)

    @property
    def provider(self) -> str:
        return f"{self.distribution}=={self.version}" if self.version else self.distribution

    def load(self) -> Any:
        if self._object is None:
            if self._entry_point is not None:
                self._object = self._entry_point.load()
            else:
                module, _, attr = self.value.partition(":")
                obj = importlib.import_module(module)
                for part in attr.split(".") if attr else ():
                    obj = getattr(obj, part)
                self._object = obj
        return self._object


def _dist_of(ep: Any) -> tuple[str, str]:
    dist = getattr(ep, "dist", None)
    if dist is None:
        return ("<unknown distribution>", "")
    name = getattr(dist, "name", None) or dist.metadata["Name"]
    return (str(name), str(getattr(dist, "version", "") or ""))


EntryPointSource = Callable[[str], Iterable[Any]]


def _installed_entry_points(group: str) -> Iterable[Any]:
    return importlib.metadata.entry_points(group=group)


class PluginKind:
    """All plugins of one kind, e.g. ``PluginKind("backbones", Backbone)``.

    ``source(group)`` yields entry points (default: the installed distributions'); tests pass a fake.
    ``checker`` is the ``"module:function"`` of the behavioural contract suite for this kind.
    """

    def __init__(
        self,
        kind: str,
        contract: type[Contract],
        checker: str,
        source: EntryPointSource = _installed_entry_points,
    ) -> None:
        self.kind = kind
        self.group = f"semcorr.{kind}"
        self.contract = contract
        self.checker = checker
        self._source = source
        self._specs: dict[str, PluginSpec] | None = None
        self._aliases: dict[str, str] = {}
        self._local: list[PluginSpec] = []

    # ---------------------------------------------------------------- discovery
    def _discover(self) -> dict[str, PluginSpec]:
        if self._specs is not None:
            return self._specs
        by_target: dict[tuple[str, str, str], list[Any]] = {}
        claimed: dict[str, tuple[str, str, str]] = {}
        for ep in self._source(self.group):
            dist, version = _dist_of(ep)
            target = (ep.value, dist, version)
            previous = claimed.get(ep.name)
            if previous is not None and previous != target:
                raise PluginConflictError(
                    f"{self.group}: plugin name {ep.name!r} is registered twice: by "
                    f"{previous[1]}=={previous[2]} ({previous[0]}) and by {dist}=={version} ({ep.value}). "
                    "Uninstall one of the two distributions or rename one entry point."
                )
            if previous is None:
                claimed[ep.name] = target
                by_target.setdefault(target, []).append(ep)
            # previous == target: an exact duplicate (editable installs list one twice) — dropped
        specs: dict[str, PluginSpec] = {}
        aliases: dict[str, str] = {}
        for (value, dist, version), eps in by_target.items():
            names = sorted({ep.name for ep in eps})
            dotted = [n for n in names if "." in n]
            canonical = dotted[0] if dotted else names[0]
            ep = next(e for e in eps if e.name == canonical)
            spec = PluginSpec(canonical, value, dist, version, tuple(n for n in names if n != canonical), ep)
            specs[canonical] = spec
            for alias in spec.aliases:
                aliases[alias] = canonical
        self._specs, self._aliases = specs, aliases
        for spec in self._local:
            self._add(spec)
        return specs

    def _add(self, spec: PluginSpec) -> None:
        assert self._specs is not None
        for name in (spec.name, *spec.aliases):
            owner = self._specs.get(self._aliases.get(name, name))
            if owner is not None and owner is not spec:
                raise PluginConflictError(
                    f"{self.group}: plugin name {name!r} is registered twice: by {owner.provider} "
                    f"({owner.value}) and by {spec.provider} ({spec.value})."
                )
        self._specs[spec.name] = spec
        for alias in spec.aliases:
            self._aliases[alias] = spec.name

    def register(self, name: str, obj: Any, aliases: Iterable[str] = ()) -> Any:
        """Register ``obj`` (a class or factory) under ``name`` in this process."""
        value = f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', repr(obj))}"
        spec = PluginSpec(name, value, LOCAL_DIST, "", tuple(aliases), None, obj)
        if self._specs is None:
            self._local.append(spec)
        else:
            self._add(spec)
            self._local.append(spec)
        return obj

    def unregister(self, name: str) -> None:
        """Remove an in-process registration (entry-point plugins cannot be removed)."""
        self._local = [s for s in self._local if s.name != name]
        if self._specs is not None:
            spec = self._specs.get(name)
            if spec is not None and spec.distribution == LOCAL_DIST:
                del self._specs[name]
                for alias in spec.aliases:
                    self._aliases.pop(alias, None)

    def refresh(self) -> None:
        """Forget discovered entry points (after installing a distribution in a running process)."""
        self._specs = None
        self._aliases = {}

    # ---------------------------------------------------------------- lookup
    def specs(self) -> list[PluginSpec]:
        return sorted(self._discover().values(), key=lambda s: s.name)

    def names(self, include_aliases: bool = False) -> list[str]:
        specs = self._discover()
        names = list(specs)
        if include_aliases:
            names += list(self._aliases)
        return sorted(names)

    def list(self, pattern: str = "*") -> list[str]:
        """Canonical names matching a shell ``pattern`` (a pattern matching an alias selects its plugin)."""
        specs = self._discover()
        hits = {n for n in specs if fnmatch.fnmatchcase(n, pattern)}
        hits |= {c for a, c in self._aliases.items() if fnmatch.fnmatchcase(a, pattern)}
        return sorted(hits)

    def canonical(self, name: str) -> str:
        specs = self._discover()
        if name in specs:
            return name
        if name in self._aliases:
            return self._aliases[name]
        every = self.names(include_aliases=True)
        close = difflib.get_close_matches(name, every, n=3, cutoff=0.5)
        hint = f" Did you mean: {', '.join(close)}?" if close else ""
        available = ", ".join(every) if every else "(none installed)"
        raise UnknownPluginError(
            f"unknown {self.contract.kind} {name!r} (entry-point group {self.group}).{hint} "
            f"Available: {available}. Run `semcorr plugins list` to see where each comes from."
        )

    def spec(self, name: str) -> PluginSpec:
        return self._discover()[self.canonical(name)]

    def load(self, name: str) -> Any:
        """Import and return the plugin object (class or factory) registered under ``name``."""
        spec = self.spec(name)
        try:
            obj = spec.load()
        except Exception as exc:
            raise PluginLoadError(
                f"{self.contract.kind} plugin {spec.name!r} ({spec.value}, from {spec.provider}) failed to "
                f"import: {type(exc).__name__}: {exc}"
            ) from exc
        if isinstance(obj, type) and not issubclass(obj, self.contract):
            raise PluginContractError(
                f"{self.contract.kind} plugin {spec.name!r} ({spec.value}, from {spec.provider}) breaks the "
                f"contract: {obj.__qualname__} must subclass {self.contract.__module__}."
                f"{self.contract.__qualname__}"
            )
        if not callable(obj):
            raise PluginContractError(
                f"{self.contract.kind} plugin {spec.name!r} ({spec.value}, from {spec.provider}) breaks the "
                f"contract: the entry point must name a class or factory, got {type(obj).__name__}"
            )
        return obj

    def load_all(self) -> dict[str, Any]:
        """Load every plugin; one that fails is skipped with one warning line."""
        loaded = {}
        for name in self.names():
            try:
                loaded[name] = self.load(name)
            except PluginError as exc:
                log.warning("skipping %s", exc)
        return loaded

    def create(self, name: str, **kwargs: Any) -> Any:
        """Build the plugin ``name`` with ``kwargs`` and check the instance against the contract."""
        factory = self.load(name)
        spec = self.spec(name)
        instance = factory(**kwargs)
        self.validate(instance, spec)
        if getattr(instance, "plugin_name", None) is None:
            try:
                instance.plugin_name = spec.name
            except AttributeError:  # pragma: no cover - frozen objects
                pass
        return instance

    def validate(self, instance: Any, spec: PluginSpec) -> None:
        where = f"{self.contract.kind} plugin {spec.name!r} ({spec.value}, from {spec.provider})"
        if not isinstance(instance, self.contract):
            raise PluginContractError(
                f"{where} breaks the contract: it built a {type(instance).__qualname__}, which is not a "
                f"{self.contract.__module__}.{self.contract.__qualname__}"
            )
        problems = instance.check_instance()
        if problems:
            raise PluginContractError(f"{where} breaks the contract: " + "; ".join(problems))

    def check(self, name: str, **kwargs: Any) -> Any:
        """Run the behavioural contract suite on plugin ``name`` (raises AssertionError on failure)."""
        module, _, func = self.checker.partition(":")
        checker = getattr(importlib.import_module(module), func)
        factory = self.load(name)
        params = {**getattr(factory, "contract_test_kwargs", dict)(), **kwargs}
        instance = self.create(name, **params)
        checker(instance)
        return instance


BACKBONES = PluginKind("backbones", Backbone, "semcorr.testing.backbones:check_backbone")
ROI_ESTIMATORS = PluginKind("roi_estimators", RoIEstimator, "semcorr.testing.roi_estimators:check_roi_estimator")
PART_MATCHERS = PluginKind("part_matchers", PartMatcher, "semcorr.testing.part_matchers:check_part_matcher")
TRACKERS = PluginKind("trackers", Tracker, "semcorr.testing.trackers:check_tracker")
MODELS = PluginKind("models", CrossPoseModel, "semcorr.testing.models:check_model")

#: every plugin kind, keyed by the name used in ``semcorr plugins list --json``
KINDS: dict[str, PluginKind] = {k.kind: k for k in (BACKBONES, ROI_ESTIMATORS, PART_MATCHERS, TRACKERS, MODELS)}


def get_kind(kind: str) -> PluginKind:
    try:
        return KINDS[kind]
    except KeyError:
        raise UnknownPluginError(f"unknown plugin kind {kind!r}; kinds are: {', '.join(KINDS)}") from None


def register(kind: str, name: str, aliases: Iterable[str] = ()) -> Callable[[Any], Any]:
    """Decorator registering a class in-process: ``@register("backbones", "my_net.v1", aliases=["my"])``."""

    def decorate(obj: Any) -> Any:
        return get_kind(kind).register(name, obj, aliases)

    return decorate


# timm-style factories, one pair per kind
create_backbone = BACKBONES.create
list_backbones = BACKBONES.list
create_roi_estimator = ROI_ESTIMATORS.create
list_roi_estimators = ROI_ESTIMATORS.list
create_part_matcher = PART_MATCHERS.create
list_part_matchers = PART_MATCHERS.list
create_tracker = TRACKERS.create
list_trackers = TRACKERS.list
create_model = MODELS.create
list_models = MODELS.list
