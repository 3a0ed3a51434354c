"""Plugin registry: one :class:`PluginKind` per entry-point group.

Plugins are discovered once per kind from ``importlib.metadata.entry_points(group="semcorr.<kind>")``
and loaded lazily: only the plugin a caller selects is imported. Several entry-point names that point to
the same object in the same distribution are one plugin with aliases (the name containing a ``.`` — the
``arch.tag`` form — is the canonical one). In-process registration (:func:`register`) serves notebooks and
tests; it follows the same rules.

Errors are specific and only hit the plugin a caller selects: an unknown name lists close matches and all
names; a name that two distributions register is a :class:`PluginConflictError` naming both (the rest of
the kind, including the other names of both plugins, keeps working; discovery logs one warning per name
per process); a selected plugin that fails to import re-raises with its name; an instance that breaks its
kind's contract raises :class:`PluginContractError`. Every one is a :class:`semcorr.errors.SemcorrError`.
"""

from __future__ import annotations

import difflib
import fnmatch
import importlib
import importlib.metadata
import inspect
import logging
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

from semcorr.contracts import Backbone, CrossPoseModel, PartMatcher, RoIEstimator, Task, Tracker
from semcorr.contracts.base import Contract
from semcorr.errors import SemcorrError

log = logging.getLogger(__name__)

LOCAL_DIST = "<in-process>"

#: keys of the warnings already logged in this process (each conflict / broken plugin warns once)
_warned: set[tuple[Any, ...]] = set()


def _warn_once(key: tuple[Any, ...], message: str, *args: Any) -> None:
    if key not in _warned:
        _warned.add(key)
        log.warning(message, *args)


class PluginError(SemcorrError):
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
    """One discovered plugin: its names, where its object lives and which distribution provides it.

    ``conflicts`` are the names this plugin registers that another distribution registers too; they
    select nothing. A plugin all of whose names conflict has no selectable name (its ``name`` is then one
    of ``conflicts``) and is only listed.
    """

    name: str
    value: str  # "module:attr"
    distribution: str
    version: str
    aliases: tuple[str, ...] = ()
    conflicts: tuple[str, ...] = ()
    _entry_point: Any = field(default=None, repr=False, compare=False)
    _object: Any = field(default=None, repr=False, compare=False)

    @property
    def provider(self) -> str:
        return f"{self.distribution}=={self.version}" if self.version else self.distribution

    @property
    def selectable(self) -> bool:
        return self.name not in self.conflicts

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


def _canonical_of(names: Iterable[str]) -> str:
    """The dotted ``arch.tag`` name if there is one (the first in sort order), else the first name."""
    names = sorted(names)
    dotted = [n for n in names if "." in n]
    return dotted[0] if dotted else names[0]


def _and(items: list[str]) -> str:
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


EntryPointSource = Callable[[str], Iterable[Any]]


def _installed_entry_points(group: str) -> Iterable[Any]:
    return importlib.metadata.entry_points(group=group)


@dataclass
class _Target:
    """Every entry-point name of one (object, distribution, version), or one in-process registration."""

    value: str
    distribution: str
    version: str
    names: dict[str, Any]  # name -> entry point (None for in-process registrations)
    obj: Any = None
    primary: str | None = None  # the canonical name an in-process registration chose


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
        self._targets: list[_Target] | None = None  # entry points, read once
        self._local: list[_Target] = []
        self._specs: dict[str, PluginSpec] | None = None  # selectable plugins by canonical name
        self._aliases: dict[str, str] = {}
        self._conflicts: dict[str, list[PluginSpec]] = {}  # conflicting name -> every plugin claiming it
        self._unselectable: list[PluginSpec] = []  # plugins whose every name conflicts

    # ---------------------------------------------------------------- discovery
    def _read_entry_points(self) -> list[_Target]:
        targets: dict[tuple[str, str, str], _Target] = {}
        for ep in self._source(self.group):
            dist, version = _dist_of(ep)
            target = targets.setdefault((ep.value, dist, version), _Target(ep.value, dist, version, {}))
            target.names.setdefault(ep.name, ep)  # an exact duplicate (editable installs list one twice) is dropped
        return list(targets.values())

    def _discover(self) -> dict[str, PluginSpec]:
        if self._specs is not None:
            return self._specs
        if self._targets is None:
            self._targets = self._read_entry_points()
        targets = [*self._targets, *self._local]
        claims: dict[str, list[_Target]] = {}
        for target in targets:
            for name in target.names:
                claims.setdefault(name, []).append(target)
        conflicted = {name for name, owners in claims.items() if len(owners) > 1}
        specs: dict[str, PluginSpec] = {}
        aliases: dict[str, str] = {}
        by_target: dict[int, PluginSpec] = {}
        unselectable: list[PluginSpec] = []
        for target in targets:
            free = [n for n in target.names if n not in conflicted]
            taken = tuple(sorted(n for n in target.names if n in conflicted))
            canonical = target.primary if target.primary in free else _canonical_of(free or taken)
            spec = PluginSpec(
                name=canonical, value=target.value, distribution=target.distribution, version=target.version,
                aliases=tuple(sorted(n for n in free if n != canonical)), conflicts=taken,
                _entry_point=target.names.get(canonical), _object=target.obj,
            )
            by_target[id(target)] = spec
            if free:
                specs[canonical] = spec
                for alias in spec.aliases:
                    aliases[alias] = canonical
            else:
                unselectable.append(spec)
        self._specs, self._aliases, self._unselectable = specs, aliases, unselectable
        self._conflicts = {name: [by_target[id(t)] for t in claims[name]] for name in sorted(conflicted)}
        for name, owners in self._conflicts.items():
            _warn_once(
                ("conflict", self.group, name, tuple((o.provider, o.value) for o in owners)),
                "%s: plugin name %r is registered by %s; selecting it fails until one of them is uninstalled "
                "or renames it (every other plugin works; `semcorr plugins list` shows both)",
                self.group, name, _and([f"{o.provider} ({o.value})" for o in owners]),
            )
        return specs

    def register(self, name: str, obj: Any, aliases: Iterable[str] = ()) -> Any:
        """Register ``obj`` (a class or factory) under ``name`` in this process.

        A name another plugin already has is a :class:`PluginConflictError` here and now.
        """
        value = f"{getattr(obj, '__module__', '?')}:{getattr(obj, '__qualname__', repr(obj))}"
        self._discover()
        for taken in (name, *aliases):
            owner = self._specs.get(self._aliases.get(taken, taken)) if self._specs is not None else None
            owners = [owner] if owner is not None else self._conflicts.get(taken, [])
            if owners:
                raise PluginConflictError(
                    f"{self.group}: plugin name {taken!r} is already registered by "
                    f"{_and([f'{o.provider} ({o.value})' for o in owners])}; register {value} under another name"
                )
        self._local.append(_Target(value, LOCAL_DIST, "", {n: None for n in (name, *aliases)}, obj, name))
        self._specs = None  # rebuilt on the next lookup
        return obj

    def unregister(self, name: str) -> None:
        """Remove an in-process registration (entry-point plugins cannot be removed)."""
        self._local = [t for t in self._local if t.primary != name]
        self._specs = None

    def refresh(self) -> None:
        """Forget discovered entry points (after installing a distribution in a running process)."""
        self._targets = None
        self._specs = None

    # ---------------------------------------------------------------- lookup
    def specs(self, include_unselectable: bool = False) -> list[PluginSpec]:
        """Every selectable plugin, sorted by name; with ``include_unselectable`` also those whose every
        name conflicts with another distribution's (for listings)."""
        found = list(self._discover().values())
        if include_unselectable:
            found += self._unselectable
        return sorted(found, key=lambda s: (s.name, s.provider))

    def names(self, include_aliases: bool = False) -> list[str]:
        """Selectable names: canonical ones (and aliases). Conflicting names are in :meth:`conflicts`."""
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

    def conflicts(self, pattern: str = "*") -> dict[str, list[PluginSpec]]:
        """Names matching ``pattern`` that several distributions register → the plugins registering each."""
        self._discover()
        return {n: owners for n, owners in self._conflicts.items() if fnmatch.fnmatchcase(n, pattern)}

    def _conflict_error(self, name: str) -> PluginConflictError:
        owners = self._conflicts[name]
        providers = [
            f"this process (register({name!r}) of {o.value})" if o.distribution == LOCAL_DIST
            else f"{o.provider} (entry point {name} = {o.value})"
            for o in owners
        ]
        others = [f"{o.provider}'s as {o.name!r}" for o in owners if o.selectable]
        still = f" The other names still work: {_and(others)}." if others else ""
        dists = sorted({o.distribution for o in owners if o.distribution != LOCAL_DIST})
        third_party = [d for d in dists if d != "semcorr"]  # uninstalling semcorr removes every built-in
        uninstall = " or ".join(f"`pip uninstall {d}`" for d in (third_party or dists))
        fix = f"uninstall one ({uninstall})" if uninstall else "unregister one"
        if uninstall and any(o.distribution == LOCAL_DIST for o in owners):
            fix += ", register the in-process one under another name"
        return PluginConflictError(
            f"{self.group}: plugin name {name!r} is registered by {len(owners)} distributions: "
            f"{_and(providers)}, so it selects neither. To fix, {fix}, or rename the entry point in one "
            f"distribution's pyproject.toml and reinstall it.{still}"
        )

    def canonical(self, name: str) -> str:
        specs = self._discover()
        if name in specs:
            return name
        if name in self._aliases:
            return self._aliases[name]
        if name in self._conflicts:
            raise self._conflict_error(name)
        every = self.names(include_aliases=True)
        close = difflib.get_close_matches(name, every + list(self._conflicts), n=3, cutoff=0.5)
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
        """Load every selectable plugin; one that fails is skipped with one warning line (once per process)."""
        loaded = {}
        for name in self.names():
            try:
                loaded[name] = self.load(name)
            except PluginError as exc:
                spec = self.spec(name)
                _warn_once(("load", self.group, name, spec.provider, spec.value), "skipping %s",
                           " ".join(str(exc).split()))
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
        """Run the behavioural contract suite on plugin ``name`` (raises AssertionError on failure).

        The instance is built with the plugin's ``contract_test_kwargs()`` updated by ``kwargs``. A checker
        that takes ``factory`` and ``kwargs`` also gets the plugin object and those arguments, to build
        more instances (determinism across instances, ``config()`` coverage).
        """
        module, _, func = self.checker.partition(":")
        checker = getattr(importlib.import_module(module), func)
        factory = self.load(name)
        params = {**getattr(factory, "contract_test_kwargs", dict)(), **kwargs}
        instance = self.create(name, **params)
        accepted = inspect.signature(checker).parameters
        if "factory" in accepted and "kwargs" in accepted:
            checker(instance, factory=factory, kwargs=params)
        else:
            checker(instance)
        return instance


BACKBONES = PluginKind("backbones", Backbone, "semcorr.testing.backbones:check_backbone")
ROI_ESTIMATORS = PluginKind("roi_estimators", RoIEstimator, "semcorr.testing.roi_estimators:check_roi_estimator")
PART_MATCHERS = PluginKind("part_matchers", PartMatcher, "semcorr.testing.part_matchers:check_part_matcher")
TRACKERS = PluginKind("trackers", Tracker, "semcorr.testing.trackers:check_tracker")
MODELS = PluginKind("models", CrossPoseModel, "semcorr.testing.models:check_model")
TASKS = PluginKind("tasks", Task, "semcorr.testing.tasks:check_task")

#: every plugin kind, keyed by the name used in ``semcorr plugins list --json``
KINDS: dict[str, PluginKind] = {k.kind: k for k in (BACKBONES, ROI_ESTIMATORS, PART_MATCHERS, TRACKERS, MODELS,
                                                    TASKS)}


def get_kind(kind: str) -> PluginKind:
    try:
        return KINDS[kind]
    except KeyError:
        close = difflib.get_close_matches(kind, list(KINDS), n=1)
        hint = f" Did you mean {close[0]!r}?" if close else ""
        raise UnknownPluginError(f"unknown plugin kind {kind!r}.{hint} Kinds are: {', '.join(KINDS)}") from None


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
create_task = TASKS.create
list_tasks = TASKS.list
