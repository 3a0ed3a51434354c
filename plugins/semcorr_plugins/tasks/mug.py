"""The two mug tasks of the paper's simulated evaluation (section V-A) as task plugins: Mug-Pour (a mug pours
balls into another) and Mug-Rack (a mug hangs on a rack's peg). Their objects are procedural mugs (train and
test families differ in shape and texture, :func:`semcorr.sim.generate_mugs`) or the user's
(:func:`semcorr.sim.user_objects_from_file`); the success checks are physical (PyBullet)."""

from __future__ import annotations

import argparse
from typing import Any, Callable

import numpy as np

from semcorr.contracts.task import Task, TaskResult
from semcorr.sim import DEFAULT_POUR_APPROACH, POUR_APPROACHES, RACK_PLACEMENTS

#: a family name the bench passes for its generated objects; anything else is a user objects file
FAMILIES = ("train", "test")

#: a Mug-Rack test scene sees the handle "as a demonstration did" when their handle_view_deg differ by at most this
NEAR_VIEW_DEG = 45.0

#: the published numbers the report prints under its table
PAPER_NOTE = ("Paper (Fig. 5 / section V-B): Mug-Pour 66/68/78 % vs TAX-Pose 53/55/56 % (1/2/5 shots); Mug-Rack "
              "arbitrary 78 % vs 41 %, upright 100 % both.")


def _mugs(family: str, n: int) -> list[Any]:
    from semcorr.sim import generate_mugs, user_objects_from_file

    return generate_mugs(family, n, seed=0) if family in FAMILIES else user_objects_from_file(family)


class _SimTask(Task):
    """What both mug tasks share: the :mod:`semcorr.sim` functions named by ``_sim_names`` (demonstration,
    scene, evaluator), called with the task's :class:`semcorr.sim.DemoConfig` (``_sim``); the user objects
    check of the oracle pose (``_oracle``) and the pose diagnostics of a prediction."""

    #: names in :mod:`semcorr.sim`: (demonstration, test scene, evaluator)
    _sim_names: tuple[str, str, str]
    object_noun = "mugs"
    paper_note = PAPER_NOTE

    def _sim(self, setting: str, render_trajectory: bool = False):
        raise NotImplementedError

    def _fn(self, i: int):
        import semcorr.sim

        return getattr(semcorr.sim, self._sim_names[i])

    def demonstration(self, a, b, seed: int, setting: str):
        return self._fn(0)(a, b, seed=seed, config=self._sim(setting))

    def scene(self, a, b, seed: int, setting: str):
        return self._fn(1)(a, b, seed=seed, config=self._sim(setting))

    def recording(self, a, b, seed: int, setting: str):
        return self._fn(0)(a, b, seed=seed, config=self._sim(setting, render_trajectory=True))

    def evaluate(self, scene, T_goal_from_observed) -> TaskResult:
        from semcorr.bench.oneshot import scene_goal_world
        from semcorr.sim import asset_from_meta

        return self._fn(2)(asset_from_meta(scene.meta["asset_a"]), asset_from_meta(scene.meta["asset_b"]),
                           scene_goal_world(scene, np.asarray(T_goal_from_observed, float)),
                           np.asarray(scene.meta["T_world_from_b"], float))

    def prediction_details(self, scene, T_goal_from_observed) -> dict[str, Any]:
        from semcorr.bench.oneshot import pose_diagnostics

        return pose_diagnostics(scene, np.asarray(T_goal_from_observed, float))

    def _oracle(self, asset) -> None:
        """Make the oracle pose of ``asset`` with itself (ValueError when it cannot be made)."""
        raise NotImplementedError

    #: what the oracle does, in an error on a user object it cannot pose
    _oracle_what = ""

    def _check_entry(self, i: int, entries: list[dict], test_pairs: list[int]) -> None:
        """What the task needs of user object ``i`` besides its oracle pose (ValueError naming it otherwise)."""

    def check_test_objects(self, entries: list[dict], test_pairs: list[int]) -> None:
        from semcorr.sim.assets import ObjectAsset

        for i, entry in enumerate(entries):
            self._check_entry(i, entries, test_pairs)
            try:
                self._oracle(ObjectAsset(entry["name"], "user", entry["path"], geometry=entry["geometry"]))
            except ValueError as exc:
                raise ValueError(f"objects[{i}] ({entry['name']!r}).geometry: the oracle cannot {self._oracle_what} "
                                 f"({exc}); check that the geometry is the mesh's, in metres in its frame "
                                 "(outer_radius_top, inner radii, handle_center, handle_opening), or remove the "
                                 "object from the file") from None


class MugPour(_SimTask):
    """Mug-Pour: every ordered pair of a family's mugs (A pours into B, A ≠ B or not: 5 mugs → 25 pairs);
    success is the fraction of A's balls that land in B, 0 on a collision (:func:`semcorr.sim.evaluate_pour`).

    ``pour_approach``: the side of B's rim the demonstrations and the oracle pour over
    (``semcorr.sim.DemoConfig.pour_approach``)."""

    summary = "Mug-Pour in PyBullet (paper Fig. 5): a mug pours balls into another; success vs shots"
    success_noun = "balls poured"
    verb = "pours into"
    _sim_names = ("make_pour_demo", "make_pour_scene", "evaluate_pour")
    paper = {"upright": {"semcorr": {"1": 0.66, "2": 0.68, "5": 0.78}, "taxpose": {"1": 0.53, "2": 0.55, "5": 0.56}}}

    def __init__(self, pour_approach: str = DEFAULT_POUR_APPROACH) -> None:
        if pour_approach not in POUR_APPROACHES:
            raise ValueError(f"MugPour: pour_approach must be one of {POUR_APPROACHES}, got {pour_approach!r}")
        self.pour_approach = pour_approach

    def config(self) -> dict[str, Any]:
        # the default is left out: the records of runs made before the setting existed stay valid
        return {} if self.pour_approach == DEFAULT_POUR_APPROACH else {"pour_approach": self.pour_approach}

    def _sim(self, setting: str, render_trajectory: bool = False):
        from semcorr.sim import DemoConfig

        return DemoConfig(setting=setting, render_trajectory=render_trajectory, rack_placement="fixed",
                          pour_approach=self.pour_approach)

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        mugs = _mugs(family, n_objects)
        return [(a, b) for a in mugs for b in mugs]

    def max_pairs(self, n_objects: int) -> int:
        return n_objects ** 2

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--pour-approach", choices=POUR_APPROACHES, default=None,
                            help="the side of the target that the demonstrations and the test oracle pour from: "
                                 f"{POUR_APPROACHES[0]} (opposite its handle, a semantic part; default) or "
                                 f"{POUR_APPROACHES[1]} (the side facing the manipulator's initial position)")

    def describe(self) -> str:
        if self.pour_approach == DEFAULT_POUR_APPROACH:
            return ""
        return (" **Pour side: towards the manipulator's initial position** (demonstrations and oracle), not away "
                "from the target's handle.")

    _oracle_what = "pour from and into it"

    def _oracle(self, asset) -> None:
        from semcorr.sim.oracle import pour_pose

        pour_pose(asset, asset, np.eye(4))

    def _check_entry(self, i: int, entries: list[dict], test_pairs: list[int]) -> None:
        """A manipulator of ``test_pairs`` must hold the evaluator's balls."""
        from semcorr.sim.pour import PourConfig, ball_grid

        if i not in {j // len(entries) for j in test_pairs}:
            return
        pour = PourConfig()  # what the evaluator uses
        g = entries[i]["geometry"]
        held = len(ball_grid(g, None, pour.ball_radius))
        if held < pour.n_balls:
            raise ValueError(
                f"objects[{i}] ({entries[i]['name']!r}).geometry: its cavity (floor_height {g.floor_height:.3f} m "
                f"to rim_height {g.rim_height:.3f} m, inner radius {g.inner_radius_bottom:.3f}–"
                f"{g.inner_radius_top:.3f} m) holds {held} of the {pour.n_balls} balls "
                f"({1000 * pour.ball_radius:g} mm radius) the pour evaluator fills a manipulator with; give the "
                "cavity of the mesh in metres (rim_height − floor_height, inner_radius_bottom, inner_radius_top), "
                "or, for a cup that small, remove it from the file (it cannot pour in Mug-Pour)")

    def training_details(self, module, pairs: Callable[[], list], demos: Callable[[], list], yaws: int,
                         previous: dict[str, Any] | None) -> dict[str, Any]:
        """``train_pour_fit``: where the model puts the mouth on its own training pairs, predicted as the test
        pairs are (``yaws`` test-time yaws; no refinement): ``{"yaws", "pairs": [{"mouth_offset_mm",
        "tilt_err_deg"}, ...]}`` against the demonstrated (oracle) pose. Unlike the bench's ``train_fit``, the spin
        about the mug's own axis, which pouring does not feel, does not count. Kept from ``previous`` when its
        yaws are the same."""
        from semcorr.bench.oneshot import pose_diagnostics

        kept = (previous or {}).get("train_pour_fit")
        if kept is not None and kept.get("yaws") == yaws:
            return {"train_pour_fit": kept}
        fit = []
        for pair, demo in zip(pairs(), demos()):
            T = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b, up=pair.up,
                                         yaws=yaws)
            d = pose_diagnostics(demo, T)
            fit.append({"mouth_offset_mm": d["mouth_offset_mm"], "tilt_err_deg": d["tilt_err_deg"]})
        return {"train_pour_fit": {"yaws": int(yaws), "pairs": fit}}

    def diagnostics(self, runs: list[dict[str, Any]], details: list[dict[str, Any]]) -> dict[str, Any]:
        """Median mouth offset (mm) and absolute tilt error (deg) on the test pairs and on the models' own
        training pairs (``train_pour_fit``), the mean share of balls left in A and spilled."""
        from semcorr.bench.report import mean_or_none, median_or_none

        pour_fit = [f for r in runs for f in (r.get("train_pour_fit") or {}).get("pairs", [])]
        out: dict[str, Any] = {}
        for key, name in (("mouth_offset_mm", "median_mouth_offset_mm"), ("tilt_err_deg", "median_abs_tilt_err_deg")):
            out[name] = median_or_none(abs(d[key]) for d in details if key in d)
            out[f"train_{name}"] = median_or_none(abs(f[key]) for f in pour_fit)
        for key in ("left_in_a", "spilled"):
            out[f"mean_{key}"] = mean_or_none(d[key] for d in details if key in d)
        return out

    def diagnostics_table(self, rows) -> list[str]:
        from semcorr.bench.report import fit_text, percent

        def pour_fit(d: dict[str, Any]) -> str:
            mouth, tilt = d.get("train_median_mouth_offset_mm"), d.get("train_median_abs_tilt_err_deg")
            return "–" if mouth is None else f"{mouth} mm / {tilt}°"

        lines = ["Where the balls go (all seeds; medians of the mouth's horizontal offset and of the tilt error "
                 "against the oracle pose). \"Mouth / tilt on training pairs\": the same two medians on the models' "
                 "own training pairs, predicted as the test pairs are (same yaws); when they are as large as on the "
                 "test pairs, the model has under-fit its demonstrations. \"Fit on training pairs\": the whole "
                 "pose on those pairs (no augmentation, no yaws); it also counts the spin about the mug's axis, "
                 "which pouring does not feel.", "",
                 "| method | shots | mouth offset | tilt error | mouth / tilt on training pairs | left in A | spilled | "
                 "collisions | fit on training pairs |",
                 "|---|---|---|---|---|---|---|---|---|"]
        for m, k, d in rows:
            lines.append(f"| `{m}` | {k} | {d.get('median_mouth_offset_mm')} mm | {d.get('median_abs_tilt_err_deg')}° | "
                         f"{pour_fit(d)} | {percent(d.get('mean_left_in_a'))} | {percent(d.get('mean_spilled'))} | "
                         f"{d['collisions']}/{d['predictions']} | {fit_text(d)} |")
        return lines


class MugRack(_SimTask):
    """Mug-Rack: each mug of a family with each of ``n_racks`` racks (``rack_pegs`` pegs each; None = 1–3,
    drawn per rack), repeated until the pool holds the pairs asked for (each copy gets its own scene seed from
    the bench); success is the mug hanging at rest on the rack, off the table (:func:`semcorr.sim.evaluate_rack`).
    As in TAX-Pose / NDF by default: one rack with one peg standing at a fixed place (``rack_placement``
    ``"fixed"``; ``"random"`` moves it like a mug)."""

    summary = "Mug-Rack in PyBullet (paper section V-A): a mug hangs on a rack's peg; success vs shots"
    success_noun = "mugs hung"
    verb = "hangs on"
    _sim_names = ("make_rack_demo", "make_rack_scene", "evaluate_rack")
    paper = {"arbitrary": {"semcorr": {"": 0.78}, "taxpose": {"": 0.41}},
             "upright": {"semcorr": {"": 1.0}, "taxpose": {"": 1.0}}}

    def __init__(self, n_racks: int = 1, rack_pegs: int | None = 1, rack_placement: str = "fixed") -> None:
        if isinstance(n_racks, bool) or int(n_racks) != n_racks or n_racks < 1:
            raise ValueError(f"MugRack: n_racks must be a positive int, got {n_racks!r}")
        if rack_pegs is not None and (isinstance(rack_pegs, bool) or int(rack_pegs) != rack_pegs or rack_pegs < 1):
            raise ValueError(f"MugRack: rack_pegs must be a positive int or None (1–3 per rack), got {rack_pegs!r}")
        if rack_placement not in RACK_PLACEMENTS:
            raise ValueError(f"MugRack: rack_placement must be one of {RACK_PLACEMENTS}, got {rack_placement!r}")
        self.n_racks, self.rack_pegs, self.rack_placement = int(n_racks), rack_pegs, rack_placement

    def config(self) -> dict[str, Any]:
        return {"n_racks": self.n_racks, "rack_pegs": self.rack_pegs, "rack_placement": self.rack_placement}

    def _sim(self, setting: str, render_trajectory: bool = False):
        from semcorr.sim import DemoConfig

        return DemoConfig(setting=setting, render_trajectory=render_trajectory, rack_placement=self.rack_placement,
                          pour_approach=DEFAULT_POUR_APPROACH)

    def pairs(self, family: str, n_objects: int, n_pairs: int) -> list[tuple[Any, Any]]:
        from semcorr.sim import generate_rack

        mugs = _mugs(family, n_objects)
        racks = [generate_rack(i, seed=0, n_pegs=self.rack_pegs) for i in range(self.n_racks)]
        base = [(m, r) for m in mugs for r in racks]
        copies = -(-max(n_pairs, 1) // len(base))
        return [pair for _ in range(copies) for pair in base]

    @classmethod
    def add_arguments(cls, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--rack-placement", choices=RACK_PLACEMENTS, default=None,
                            help="fixed: the rack stands at one place with its peg towards the camera's right, as in "
                                 "TAX-Pose / NDF (default); random: random place and yaw in every scene")
        parser.add_argument("--racks", dest="n_racks", type=int, default=None, metavar="N",
                            help="racks 0..N-1 in the pool (default 1)")
        parser.add_argument("--rack-pegs", type=int, default=None, metavar="K",
                            help="pegs per rack (default 1; 0 = 1–3 drawn per rack)")

    @classmethod
    def options_from_arguments(cls, ns: argparse.Namespace) -> dict[str, Any]:
        options = super().options_from_arguments(ns)
        if options.get("n_racks", 1) < 1:
            raise ValueError(f"--racks must be >= 1, got {options['n_racks']}")
        if "rack_pegs" in options:
            if options["rack_pegs"] < 0:
                raise ValueError(f"--rack-pegs must be >= 0 (0 = drawn), got {options['rack_pegs']}")
            options["rack_pegs"] = options["rack_pegs"] or None
        return options

    def describe(self) -> str:
        pegs = ("1–3 pegs each" if self.rack_pegs is None
                else f"{self.rack_pegs} peg{'s' if self.rack_pegs != 1 else ''} each")
        where = "at a fixed place" if self.rack_placement == "fixed" else "at a random place and yaw per scene"
        return f" Racks: {self.n_racks}, {pegs}, standing {where}."

    _oracle_what = "hang it on the benchmark's rack"

    def _oracle(self, asset) -> None:
        from semcorr.sim.assets import sample_rack_params
        from semcorr.sim.oracle import hang_pose

        for i in range(self.n_racks):
            rack = sample_rack_params(i, 0, self.rack_pegs)
            for peg in range(len(rack.pegs)):
                hang_pose(asset, rack, np.eye(4), peg=peg)

    def training_details(self, module, pairs: Callable[[], list], demos: Callable[[], list], yaws: int,
                         previous: dict[str, Any] | None) -> dict[str, Any]:
        """``train_handle_view_deg``: how each training demonstration's camera sees the handle (the near / far
        split of :meth:`diagnostics`)."""
        from semcorr.bench.oneshot import pose_diagnostics

        return {"train_handle_view_deg": [pose_diagnostics(demo).get("handle_view_deg") for demo in demos()]}

    def diagnostics(self, runs: list[dict[str, Any]], details: list[dict[str, Any]]) -> dict[str, Any]:
        """Where the mugs went (on the rack, touching the table), and the success rate on test scenes that see the
        handle within :data:`NEAR_VIEW_DEG` of a training demonstration's view (``near``) or not (``far``)."""
        from semcorr.bench.report import mean_or_none

        out: dict[str, Any] = {"on_rack": sum(bool(d.get("on_rack")) for d in details),
                               "touches_table": sum(bool(d.get("touches_table")) for d in details)}
        split: dict[str, list[float]] = {"near": [], "far": []}
        for r in runs:
            train = [t for t in r.get("train_handle_view_deg") or [] if t is not None]
            for d in r.get("details", []):
                if train and d.get("handle_view_deg") is not None:
                    near = min(abs(d["handle_view_deg"] - t) for t in train) <= NEAR_VIEW_DEG
                    split["near" if near else "far"].append(float(d["success"]))
        for name, vals in split.items():
            out[f"n_{name}_view"] = len(vals)
            out[f"success_{name}_view"] = mean_or_none(vals)
        return out

    def diagnostics_table(self, rows) -> list[str]:
        from semcorr.bench.report import FIT_NOTE, fit_text, percent

        lines = [f"Where the mugs go (all seeds), and success split by whether the test scene sees the handle within "
                 f"{NEAR_VIEW_DEG:.0f}° of a demonstration's view (handle_view_deg). " + FIT_NOTE, "",
                 "| method | shots | on rack | touches table | collisions | success, near view | success, far view | "
                 "fit on training pairs |",
                 "|---|---|---|---|---|---|---|---|"]
        for m, k, d in rows:
            lines.append(f"| `{m}` | {k} | {d['on_rack']}/{d['predictions']} | {d['touches_table']}/{d['predictions']} | "
                         f"{d['collisions']}/{d['predictions']} | {percent(d['success_near_view'])} "
                         f"(n={d['n_near_view']}) | {percent(d['success_far_view'])} (n={d['n_far_view']}) | "
                         f"{fit_text(d)} |")
        return lines
