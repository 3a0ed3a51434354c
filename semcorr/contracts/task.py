"""Contract for ``semcorr.tasks``: simulated benchmark tasks (``semcorr bench TASK``)."""

from __future__ import annotations

import argparse
from abc import ABC, abstractmethod
from typing import Any, ClassVar, Protocol

from semcorr.contracts.base import Contract


class TaskResult(Protocol):
    """The simulator's verdict on one prediction: ``success`` in [0, 1] (1/0 for a yes/no task, a fraction for
    a graded one such as the share of poured balls) and ``outcome()``, a JSON-serialisable dict of what happened
    (collisions, where things ended), written into the bench's per-prediction details."""

    success: float

    def outcome(self) -> dict[str, Any]: ...


class Task(Contract, ABC):
    """A simulated interaction task: object families, scripted demonstrations, test scenes with their oracle
    pose, and a physical success check.

    Objects are drawn from a family: ``"train"`` and ``"test"`` (procedural, seeded, different in shape and
    texture), or the path of a user objects file (:func:`semcorr.sim.assets.read_user_objects`). A *pair* is
    (manipulator, manipulandum): the manipulator A is moved to its interaction pose relative to B.

    - :meth:`pairs` lists the ordered pool of pairs of a family (the bench draws its training shots and its
      test pairs from the first ``n_pairs``; the order is part of the benchmark: keep it stable).
    - :meth:`demonstration` renders a scripted demonstration of a pair (a
      :class:`semcorr.perception.io.Demonstration` whose ``meta`` records ``T_world_from_camera``,
      ``T_world_from_a``, ``T_world_from_b`` and the assets), :meth:`scene` a novel test scene of a pair (a
      :class:`semcorr.perception.io.Scene` whose ``meta`` also holds ``T_world_from_a_goal``, the oracle pose).
    - :meth:`evaluate` runs the physical check of the manipulator moved by a camera-frame
      ``T_goal_from_observed`` and returns a :class:`TaskResult`.
    - :meth:`config` is what the task's scenes depend on beyond its family, seeds and setting: it joins every
      bench run's training key, so changing it trains again (defaults may be left out, so that the records of
      runs made before a setting existed stay valid).

    ``setting`` is ``"upright"`` or ``"arbitrary"`` (the manipulator's initial orientations).

    Optional hooks, with defaults that suit any task (the bench's runner, records and report are task-agnostic
    and call them): :meth:`add_arguments` / :meth:`options_from_arguments` (the task's own ``semcorr bench
    TASK`` flags, which become its init arguments), :meth:`describe` (its settings in the report),
    :meth:`max_pairs` and :meth:`check_test_objects` (what a user objects file gives and must give),
    :meth:`recording` (the demonstration as a video, for ``semcorr make-demos``), :meth:`prediction_details` and
    :meth:`training_details` (extra fields of the per-prediction and per-run records) and :meth:`diagnostics`
    / :meth:`diagnostics_table` (its failure-analysis columns in ``results.json`` and ``results.md``).
    """

    kind: ClassVar[str] = "task"

    #: one line for listings (``semcorr bench --help``)
    summary: ClassVar[str] = ""

    #: what the bench reports counts, e.g. "balls poured", "mugs hung"
    success_noun: ClassVar[str] = "successes"
    #: what a demonstration shows, between the two objects' names: e.g. "pours into", "hangs on"
    verb: ClassVar[str] = "is placed on"
    #: published success rates (fractions) to print beside the bench's: setting → method → shots ("" = shots
    #: not stated)
    paper: ClassVar[dict[str, dict[str, dict[str, float]]]] = {}
    #: a sentence under the report's table on where :attr:`paper` comes from (empty: none)
    paper_note: ClassVar[str] = ""
    #: what the task's objects are, plural, in the report (e.g. "mugs")
    object_noun: ClassVar[str] = "objects"

    @abstractmethod
    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        """The pool of (manipulator, manipulandum) assets of ``family`` with ``n_objects`` objects per family,
        at least ``n_pairs`` long where the family allows (a user objects file may give fewer)."""

    @abstractmethod
    def demonstration(self, a: Any, b: Any, seed: int, setting: str) -> Any:
        """A scripted demonstration of A on B (seeded: the same seed gives the same frames)."""

    @abstractmethod
    def scene(self, a: Any, b: Any, seed: int, setting: str) -> Any:
        """A novel test scene of A and B with its oracle pose in ``meta["T_world_from_a_goal"]``."""

    @abstractmethod
    def evaluate(self, scene: Any, T_goal_from_observed: Any) -> TaskResult:
        """The physical check of ``scene``'s manipulator moved by ``T_goal_from_observed`` (4, 4), camera frame."""

    # ------------------------------------------------------------------ optional hooks (defaults suit any task)

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        """Add the task's own flags to its ``semcorr bench TASK`` parser (``parser``: an argparse parser or argument
        group; the bench's own flags are taken, the contract suite checks). Give each flag a ``dest`` that is an
        init argument of the task and the default ``None`` (the task's own default), so that
        :meth:`options_from_arguments` passes only what the user gave. None by default."""

    @classmethod
    def options_from_arguments(cls, ns: argparse.Namespace) -> dict[str, Any]:
        """The init arguments that the parsed flags ``ns`` give: by default the value of each of the task's own
        flags (:meth:`add_arguments`) that was given (not None), under its ``dest``. Raise ``ValueError`` naming
        the flag for a bad value (the bench shows it as an input error)."""
        own = argparse.ArgumentParser(add_help=False)
        cls.add_arguments(own)
        return {a.dest: getattr(ns, a.dest) for a in own._actions if getattr(ns, a.dest, None) is not None}

    def recording(self, a: Any, b: Any, seed: int, setting: str) -> Any:
        """The demonstration of A on B as ``semcorr make-demos`` writes it: :meth:`demonstration`'s, with every
        frame of its trajectory rendered (the bench's may render only the frames it trains on; the first and last
        frames must be the same). By default :meth:`demonstration` itself."""
        return self.demonstration(a, b, seed, setting)

    def max_pairs(self, n_objects: int) -> int | None:
        """How many pairs :meth:`pairs` gives for a family of ``n_objects`` objects, at most (the bench tests no
        more than that of a user objects file); None (the default) when the pool repeats its pairs to any length."""
        return None

    def describe(self) -> str:
        """The task's settings in words for ``results.md``: one or more sentences, each starting with a space, or
        empty for its defaults."""
        return ""

    def check_test_objects(self, entries: list[dict], test_pairs: list[int]) -> None:
        """Before any simulation, with a user objects file as the test family: raise ``ValueError`` starting
        with ``objects[i] (NAME)`` and saying what to change in the file when the task cannot test entry ``i``
        of ``entries`` (:func:`semcorr.sim.assets.read_user_objects`) in the test pairs ``test_pairs``
        (indices into :meth:`pairs`). Nothing is checked by default."""

    def prediction_details(self, scene: Any, T_goal_from_observed: Any) -> dict[str, Any]:
        """Task geometry of one test prediction for failure analysis (JSON-serialisable; joins the prediction's
        record beside :meth:`TaskResult.outcome`). Empty by default."""
        return {}

    def training_details(self, module: Any, pairs: list[Any], demos: list[Any], yaws: int,
                         previous: dict[str, Any] | None) -> dict[str, Any]:
        """Extra fields of a run's record measured on its training data: ``module`` the trained
        ``CrossPoseModule``, ``pairs`` its training pairs and ``demos`` their demonstrations, ``yaws`` the
        test-time yaws of its predictions; ``previous`` the record of an earlier run whose checkpoint is reused
        (None for a fresh fit), whose fields may be kept when still valid. Empty by default."""
        return {}

    def diagnostics(self, runs: list[dict[str, Any]], details: list[dict[str, Any]]) -> dict[str, Any]:
        """The task's failure-analysis figures over ``runs`` (the records of one method and shot count, all
        seeds) and their per-prediction ``details``; they join the bench's own (``predictions``,
        ``collisions``, ``train_fit_median_*``) in ``results.json``'s ``diagnostics``. Empty by default."""
        return {}

    def diagnostics_table(self, rows: list[tuple[str, str, dict[str, Any]]]) -> list[str]:
        """``results.md``'s failure-analysis table: markdown lines (a caption, a blank line and the table) for
        ``rows`` of (method, shots, diagnostics); empty for the bench's own table (collisions and the fit on
        the training pairs)."""
        return []

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {}
