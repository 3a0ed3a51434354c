"""Bottle-pour as a task plugin (the paper's real-world "bottle-pour", here simulated): a procedural bottle
(:mod:`semcorr.sim.bottle`: squat with a domed shoulder to train on, slim and tall with a conical shoulder and a
long neck to test on) pours 100 balls into a mug of the benchmark's families. The check is Mug-Pour's
(PyBullet: the share of balls that land in the mug, 0 on a collision), with more time for a narrow neck to
empty; the failure tables are Mug-Pour's (where the mouth goes, the tilt, the balls left in the bottle)."""

from __future__ import annotations

from typing import Any

from semcorr_plugins.tasks.mug import FAMILIES, MugPour


class BottlePour(MugPour):
    """Bottle-pour: every (bottle, mug) pair of a family (5 bottles and the family's 5 mugs → 25 pairs);
    success is the fraction of the bottle's balls that land in the mug (:func:`semcorr.sim.evaluate_bottle_pour`).

    ``pour_approach``: the side of the mug's rim the demonstrations and the oracle pour over, as in Mug-Pour."""

    summary = "Bottle-pour in PyBullet: a bottle pours balls into a mug through its narrow neck; success vs shots"
    verb = "pours into"
    object_noun = "bottles and mugs"
    _sim_names = ("make_bottle_demo", "make_bottle_scene", "evaluate_bottle_pour")
    paper: dict = {}
    paper_note = ""

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        from semcorr.sim import generate_mugs
        from semcorr.sim.bottle import generate_bottle

        if family not in FAMILIES:
            raise ValueError(f"bottle-pour: objects come from its generated families {FAMILIES}, not from a user "
                             f"objects file ({family})")
        bottles = [generate_bottle(family, i) for i in range(n_objects)]
        mugs = generate_mugs(family, n_objects, seed=0)
        return [(a, b) for a in bottles for b in mugs]

    def check_test_objects(self, entries: list[dict], test_pairs: list[int]) -> None:
        raise ValueError("bottle-pour tests its generated bottles and mugs only (the bottles' shapes, not a user "
                         "file's mug geometry, drive its oracle); use --test-objects novel or training")
