"""Contract for ``semcorr.tasks``: simulated benchmark tasks (``semcorr bench TASK``)."""

from __future__ import annotations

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

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {}
