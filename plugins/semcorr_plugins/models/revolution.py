"""A cross-pose model that sees the manipulator in its own frame: A's cloud is turned into the frame its shape
fixes (:func:`semcorr.perception.revolution.revolution_frame`: a vessel's axis of revolution, from its
bottom to its opening, and its handle's direction), then an inner cross-pose model (any registered one,
``semcorr`` by default) predicts from it, and its transform is turned back.

**Why.** One demonstration of A in one pose does not teach a network how A looks in every other pose; an
equivariant network (``semcorr_vn``) must find A's frame itself, and its frame turns with the view
(docs/equivariant-model.md). Here the frame comes from the geometry of the view, measured to follow the mug
across views (``benchmarks/frame_across_views.py``), so every pose of A reaches the inner model turned back
to about the same one.

**What is equivariant.** With ``F`` (3 × 3, rows the axes) A's frame and ``μ`` its centroid, the inner model
gets ``A' = (A − μ) Fᵀ + μ`` (A turned about its centroid into its frame) and B as given, and predicts
``T'``; the output is ``T = T' G`` with ``G`` that turn, and the inner model's ``Ṽ^B`` (where B's points are,
in A's turned frame) turned back by ``G⁻¹``. The frame follows rotations of A (``F(R·A) = F(A) Rᵀ``), so ``A'``
is the same for every pose of A and ``T(R·A, B) = T(A, B) R⁻¹``, for any weights of the inner model, to the
frame search's precision, wherever the view shows the frame's cues (the handle, and the far wall inside or
the bottom for the axis's sign; ``info`` of the frame). With ``b_frame="world"`` moving B, or the whole scene, is
the inner model's business (the framework's up-frame and yaw augmentation, as for ``semcorr``), so the model
does not claim ``se3_equivariant``. The frame is computed without gradient (a search, not a layer).

**Where B is seen from.** ``b_frame="revolution"``, for a manipulandum that is itself a vessel with a handle
(Mug-Pour's second mug): B is turned into its own revolution frame ``H`` (as A is, the same search and
``position``) before the inner model, and its answer turned back, ``T = H⁻¹ T_H`` (where A goes back by ``H⁻¹``;
``Ṽ^B``, in A's frame, as it is). The prediction then follows rigid motions of B, and of the whole scene, as it
follows A's, and demonstrations whose B stood at other yaws, or was another mug, show the inner model the same
relation: a pour over the side away from B's handle is at the same place in B's frame in every one of them.
A manipulandum without an axis of revolution (a rack) keeps ``"world"``.

**Where A is put.** ``position="keep"``: A is turned about its centroid and stays where it is, as above.
``position="frame"``: A is moved into its frame entirely, its frame's origin (the axis's point halfway between
the view's ends along the axis) onto the origin of the model's input frame, ``A' = (A − o) Fᵀ``, so ``G`` also
carries ``−F o``; with an inner model that takes A's points as given (``semcorr`` with ``centre_a=False``) a
point of the mug then reaches it at the same place whichever side of the mug the view shows, where the
centroid of the points in view moves with the view. ``T(A + s, B) = T(A, B)`` moved by ``−s`` then holds by
construction too, for any inner model.

**What the inner model is given for A at prediction.** ``a_input="view"``: A's view, turned (and moved) into
its frame, as above. ``a_input="template"``: the training pair's own A in its frame (of several pairs, with
``template_choice="nearest"`` the one whose frame's cloud lies nearest the view's; with ``"consensus"`` each one's
pose is carried over and the one nearest the others' kept), kept from training
(:meth:`~semcorr.contracts.model.CrossPoseModel.observe_training_pairs`) in the checkpoint. The inner model
then answers where the demonstration's mug goes relative to B (what it was trained on), and the new mug's
frame ``G`` carries that pose over: one demonstration teaches where B is and how its frame's mug sits there,
not how every other mug's points look. Training is the same for both (the view, augmented); before any
training pair is seen the template falls back to the view.

**Where the template's frame comes from.** ``template_frame="view"``: from the training view, as every view's
frame. A view that hides the handle guesses its direction (behind the wall in view), and with one template every
prediction inherits the guess. ``template_frame="views"``: the frame of the training view together with the more
of the same mug its demonstration's interaction frame saw (``TrainingPair.later_a``), where the two show a handle:
its axes, about the view's origin (the point every view's frame is measured from), the axis's sign kept on the
view's side. The inner model still gets the template as its view's frame put it (what it was trained on); the
correction ``C = G_view · G_views⁻¹`` between the two frames goes between the inner model's transform and the new
view's frame, ``T = T' C G``, so a new view whose frame is right is carried over as the mug the template really is.

**How a new view's handle is found.** ``view_handle_fraction`` and ``view_hidden_guess`` set the frame's handle
rules for A's view at prediction alone: a handle that peeks out beside the body with fewer points than the
default two percent (``0.01``: three of a 256-point view), and a hidden handle guessed behind the outer wall on
the camera's side (``"near_wall"``), not behind all the wall in view (the inside seen through the opening pulls
that guess). Training and the templates keep the default rules: the inner model was trained on the frames they
give, and a template framed by other rules than its training views' would sit turned from them (a template
whose view hides its handle can then be off by tens of degrees, and every prediction with it). A new view's
better frame only carries the same template pose over more accurately.

**Which point of A the pose carries over.** ``anchor="origin"``: the frame's origin (the axis's point halfway up
the view): the new mug's middle goes where the template's middle went. A new mug of another height or width then
has its rim, or its handle, elsewhere: tilted to pour, a mug 2 cm taller puts its mouth about 1 cm off.
``anchor="contact"``: the point of the template where it meets B at the inner model's pose (the mean of its
``anchor_points`` points nearest B's there), found again on the new mug at the same fraction of its height along
the axis and, across it, at the same fraction of its radius (a rim) or, beyond 1.3 radii (a handle, as
:func:`~semcorr.perception.revolution.revolution_frame` tells one) or beyond the body on the handle's side (a peg
through the loop meets its inner side; only where the template's frame found its handle, in its view or, with
``"views"``, its later ones: otherwise its ``x`` is a guess), at the same distance from the axis, and put where the
template's went:
``T = T' C S G`` with ``S`` the shift between the two, in the frame. The heights are the views' extents along the
axis (the ``extent_quantile`` quantiles, as for the origin), the radii the median distance of the points from the
axis. The shift is measured in the frame, so the exactness under motions of A is unchanged. A template whose view
does not show the part that meets B (a handle hidden behind the body, on a rack) has no contact in view: its
points nearest B are then a wall centimetres away, not a contact, and carrying the pose over there moves the new
mug off by about as much. Where those points lie farther from B on average than ``contact_within`` times the
template's body radius, the pose is carried over at the frame's origin (no shift).
"""

from __future__ import annotations

import math
from typing import Any, Literal

import torch

from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.geometry import invert_transform, local_normals, transform_points
from semcorr.perception.revolution import revolution_frame
from semcorr.registry import create_model
from semcorr_plugins.models.semcorr import _check_inputs


#: the frame search of ``train_search="fast"`` (:func:`~semcorr.perception.revolution.revolution_frame`'s)
FAST_SEARCH = {"grid": 512, "grid_points": 64, "levels": 4}


class RevolutionFrameModel(CrossPoseModel):
    """A in its revolution frame, then the ``inner`` cross-pose model (see the module's docstring).

    ``inner`` / ``inner_kwargs``: the registered model and its keyword arguments (``feature_dim`` is this
    model's). ``normals_k`` / ``normals_pool``: the neighbourhoods of A's surface normals for the frame
    (:func:`~semcorr.geometry.local_normals`). ``levels``: the frame search's refinement levels
    (:func:`~semcorr.perception.revolution.axis_of_revolution`; 10 reach about 0.0001°). ``position``: where A
    is put, ``"keep"`` (turned about its centroid) or ``"frame"`` (its frame's origin onto the input frame's
    origin; see the module's docstring). ``train_search``: the frame search while training, ``"exact"`` (the one
    of prediction) or ``"fast"`` (:data:`FAST_SEARCH`: a coarser grid on fewer points and 4 levels, about 0.1°
    and 0.2 mm from the exact one on the Mug-Rack bench's views, at about a quarter of its time); prediction
    (``eval()``) always searches with ``levels``. ``a_input``: what the inner model gets for A at prediction,
    ``"view"`` or ``"template"`` (``template_points`` points of each training pair's A, evenly spaced rows;
    see the module's docstring). ``template_frame``: where a template's frame comes from, ``"view"`` (its
    training view, as every view's) or ``"views"`` (its turn from that view together with the more of A its
    demonstration's later frames saw, ``later_a`` of
    :meth:`~semcorr.contracts.model.CrossPoseModel.observe_training_pairs`, at least ``template_points`` of
    them, where the two together show the handle; the origin stays the view's; see the module's docstring).
    ``anchor``: which point of A the template's pose carries over, ``"origin"`` (the frame's origin) or
    ``"contact"`` (where the template meets B, found again on the new mug by its height and radius, the mean of
    the template's ``anchor_points`` points nearest B; needs ``a_input="template"`` and ``position="frame"``; see
    the module's docstring). ``contact_within``: with ``"contact"``, how near B (in the template's body radii, the
    mean distance of its ``anchor_points`` points) the template must come for its contact to count; farther,
    its pose is carried over at the origin. ``template_choice``: which template a view gets where there are
    several, ``"nearest"`` (the one nearest it in shape, :meth:`nearest_template`) or ``"consensus"`` (every
    template's pose carried over, then the one nearest the others', :meth:`consensus_template`: K inner passes
    instead of one). ``b_frame``: B as given (``"world"``) or turned into its own revolution frame
    (``"revolution"``, :meth:`turn_of_b`; for a manipulandum that is a vessel; see the module's docstring).
    ``view_handle_fraction`` / ``view_hidden_guess``: the handle rules of the frame of A's view at prediction
    (:func:`~semcorr.perception.revolution.revolution_frame`'s ``handle_fraction`` and ``hidden_guess``); training
    and the templates keep that function's defaults (see the module's docstring)."""

    def __init__(self, feature_dim: int, inner: str = "semcorr", inner_kwargs: dict[str, Any] | None = None,
                 normals_k: int = 16, normals_pool: int = 256, levels: int = 10,
                 position: Literal["keep", "frame"] = "keep", train_search: Literal["exact", "fast"] = "exact",
                 a_input: Literal["view", "template"] = "view", template_points: int = 256,
                 template_frame: Literal["view", "views"] = "view", anchor: Literal["origin", "contact"] = "origin",
                 anchor_points: int = 16, contact_within: float = 0.5,
                 template_choice: Literal["nearest", "consensus"] = "nearest",
                 b_frame: Literal["world", "revolution"] = "world", view_handle_fraction: float = 0.02,
                 view_hidden_guess: Literal["wall", "near_wall"] = "wall") -> None:
        super().__init__()
        if normals_k < 3 or normals_pool < normals_k:
            raise ValueError(f"RevolutionFrameModel: normals_k must be >= 3 and normals_pool >= normals_k, got "
                             f"{normals_k} and {normals_pool}")
        if levels < 1:
            raise ValueError(f"RevolutionFrameModel: levels must be >= 1, got {levels}")
        if position not in ("keep", "frame"):
            raise ValueError(f"RevolutionFrameModel: position must be 'keep' or 'frame', got {position!r}")
        if train_search not in ("exact", "fast"):
            raise ValueError(f"RevolutionFrameModel: train_search must be 'exact' or 'fast', got {train_search!r}")
        if a_input not in ("view", "template"):
            raise ValueError(f"RevolutionFrameModel: a_input must be 'view' or 'template', got {a_input!r}")
        if b_frame not in ("world", "revolution"):
            raise ValueError(f"RevolutionFrameModel: b_frame must be 'world' or 'revolution', got {b_frame!r}")
        self._check_template_frame(template_frame, a_input)
        self._check_anchor(anchor, anchor_points, a_input, position, contact_within)
        self._check_template_choice(template_choice, a_input)
        self._check_view_rules(view_handle_fraction, view_hidden_guess)
        if template_points < 6:
            raise ValueError(f"RevolutionFrameModel: template_points must be >= 6, got {template_points}")
        self.feature_dim = int(feature_dim)
        inner_kwargs = dict(inner_kwargs or {})
        self.inner = create_model(inner, feature_dim=self.feature_dim, **inner_kwargs)
        self._config = dict(feature_dim=self.feature_dim, inner=inner, inner_kwargs=inner_kwargs,
                            normals_k=int(normals_k), normals_pool=int(normals_pool), levels=int(levels))
        self.position, self.train_search, self.a_input = position, train_search, a_input
        self.template_frame, self.anchor, self.anchor_points = template_frame, anchor, int(anchor_points)
        self.contact_within, self.template_choice = float(contact_within), template_choice
        self.b_frame = b_frame
        self.view_handle_fraction, self.view_hidden_guess = float(view_handle_fraction), view_hidden_guess
        self._set_options(view_handle_fraction=self.view_handle_fraction, view_hidden_guess=view_hidden_guess,
                          position=position, train_search=train_search, a_input=a_input,
                          template_points=int(template_points), template_frame=template_frame, anchor=anchor,
                          anchor_points=int(anchor_points), contact_within=self.contact_within,
                          template_choice=template_choice, b_frame=b_frame)
        # the training pairs' A in their frames (K, template_points, 3) and their features (K, template_points, C);
        # in the checkpoint only where they are used
        keep = a_input == "template"
        self.register_buffer("template_points_a", torch.zeros(0, int(template_points), 3), persistent=keep)
        self.register_buffer("template_feats_a", torch.zeros(0, int(template_points), self.feature_dim),
                             persistent=keep)
        # per template (K, 4, 4): from its frame as the inner model saw it (its view's) to the frame its later
        # views give, G_view · G_views⁻¹ (the identity where there are none or with "view")
        self.register_buffer("template_correction", torch.zeros(0, 4, 4), persistent=keep)
        # per template (K,): whether its frame's x is the handle's direction (its view, or with "views" its later
        # views, show the handle), not a guess from the wall in view
        self.register_buffer("template_handle", torch.zeros(0, dtype=torch.bool), persistent=keep)

    #: only the templates kept for prediction and how they are carried over depend on them
    #: (:meth:`set_prediction_kwargs`)
    prediction_kwargs = ("template_frame", "anchor", "anchor_points", "contact_within", "template_choice",
                         "view_handle_fraction", "view_hidden_guess")

    #: the options' values of the first version, whose checkpoints name none of them: :meth:`config` names an
    #: option only where it differs
    _FIRST = {"position": "keep", "train_search": "exact", "a_input": "view", "template_points": 256,
              "template_frame": "view", "anchor": "origin", "anchor_points": 16, "contact_within": 0.5,
              "template_choice": "nearest", "b_frame": "world", "view_handle_fraction": 0.02,
              "view_hidden_guess": "wall"}

    def _set_options(self, **options: Any) -> None:
        for key, value in options.items():
            self._config.pop(key, None)
            if value != self._FIRST[key]:
                self._config[key] = value

    @staticmethod
    def _check_template_option(name: str, value: str, allowed: tuple[str, ...], a_input: str, why: str) -> None:
        """``value`` one of ``allowed``; any but the first (the view's own) needs ``a_input='template'``."""
        if value not in allowed:
            raise ValueError(f"RevolutionFrameModel: {name} must be {' or '.join(map(repr, allowed))}, got {value!r}")
        if value != allowed[0] and a_input != "template":
            raise ValueError(f"RevolutionFrameModel: {name}={value!r} needs a_input='template' ({why})")

    @classmethod
    def _check_template_frame(cls, template_frame: str, a_input: str) -> None:
        cls._check_template_option("template_frame", template_frame, ("view", "views"), a_input,
                                   "only a template has later views")

    @classmethod
    def _check_template_choice(cls, template_choice: str, a_input: str) -> None:
        cls._check_template_option("template_choice", template_choice, ("nearest", "consensus"), a_input,
                                   "only templates are chosen among")

    @staticmethod
    def _check_anchor(anchor: str, anchor_points: int, a_input: str, position: str, contact_within: float) -> None:
        if anchor not in ("origin", "contact"):
            raise ValueError(f"RevolutionFrameModel: anchor must be 'origin' or 'contact', got {anchor!r}")
        if isinstance(anchor_points, bool) or not isinstance(anchor_points, int) or anchor_points < 1:
            raise ValueError(f"RevolutionFrameModel: anchor_points must be an int >= 1, got {anchor_points!r}")
        if isinstance(contact_within, bool) or not isinstance(contact_within, (int, float)) or not (
                0.0 < float(contact_within) < float("inf")):
            raise ValueError(f"RevolutionFrameModel: contact_within must be a positive number (body radii), got "
                             f"{contact_within!r}")
        if anchor == "contact" and (a_input != "template" or position != "frame"):
            raise ValueError("RevolutionFrameModel: anchor='contact' needs a_input='template' and position='frame' "
                             f"(got {a_input!r} and {position!r}): the contact is the template's, measured on the axis")

    @staticmethod
    def _check_view_rules(view_handle_fraction: float, view_hidden_guess: str) -> None:
        if isinstance(view_handle_fraction, bool) or not isinstance(view_handle_fraction, (int, float)) or not (
                0.0 <= float(view_handle_fraction) < 1.0):
            raise ValueError("RevolutionFrameModel: view_handle_fraction must be a number in [0, 1) (the share of a "
                             f"view's points a handle needs), got {view_handle_fraction!r}")
        if view_hidden_guess not in ("wall", "near_wall"):
            raise ValueError("RevolutionFrameModel: view_hidden_guess must be 'wall' or 'near_wall', got "
                             f"{view_hidden_guess!r}")

    def set_prediction_kwargs(self, **kwargs: Any) -> None:
        """Sets ``template_frame``, ``anchor``, ``anchor_points``, ``contact_within``, ``template_choice``,
        ``view_handle_fraction`` or ``view_hidden_guess`` on a trained model (observe its training pairs again
        afterwards)."""
        super().set_prediction_kwargs(**{k: v for k, v in kwargs.items() if k not in self.prediction_kwargs})
        if "template_frame" in kwargs:
            self._check_template_frame(kwargs["template_frame"], self.a_input)
        anchor, anchor_points = kwargs.get("anchor", self.anchor), kwargs.get("anchor_points", self.anchor_points)
        within = kwargs.get("contact_within", self.contact_within)
        self._check_anchor(anchor, anchor_points, self.a_input, self.position, within)
        self.template_frame = kwargs.get("template_frame", self.template_frame)
        self.anchor, self.anchor_points, self.contact_within = anchor, int(anchor_points), float(within)
        if "template_choice" in kwargs:
            self._check_template_choice(kwargs["template_choice"], self.a_input)
            self.template_choice = kwargs["template_choice"]
        fraction = kwargs.get("view_handle_fraction", self.view_handle_fraction)
        guess = kwargs.get("view_hidden_guess", self.view_hidden_guess)
        self._check_view_rules(fraction, guess)
        self.view_handle_fraction, self.view_hidden_guess = float(fraction), guess
        self._set_options(template_frame=self.template_frame, anchor=self.anchor, anchor_points=self.anchor_points,
                          contact_within=self.contact_within, template_choice=self.template_choice,
                          view_handle_fraction=self.view_handle_fraction, view_hidden_guess=guess)

    @classmethod
    def contract_test_kwargs(cls) -> dict[str, Any]:
        return {"feature_dim": 8, "inner_kwargs": {"emb_dim": 32, "heads": 4, "ff_dim": 64}, "levels": 3}

    def config(self) -> dict[str, Any]:
        return {**self._config, "inner_kwargs": dict(self._config["inner_kwargs"])}

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # a checkpoint's templates have its own count of training pairs: take their shape before loading; one
        # written before the templates had corrections gets the identity for each, one written before they said
        # whether they show the handle counts each as showing it (the contact's handle-side rule as it was then)
        if self.a_input == "template" and prefix + "template_points_a" in state_dict:
            K = len(state_dict[prefix + "template_points_a"])
            state_dict.setdefault(prefix + "template_correction",
                                  torch.eye(4, dtype=self.template_correction.dtype).repeat(K, 1, 1))
            state_dict.setdefault(prefix + "template_handle", torch.ones(K, dtype=torch.bool))
        for name in ("template_points_a", "template_feats_a", "template_correction", "template_handle"):
            if prefix + name in state_dict:
                setattr(self, name, torch.empty_like(state_dict[prefix + name]))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def observe_training_pairs(self, points_a: list[torch.Tensor], feats_a: list[torch.Tensor],
                               later_a: list[torch.Tensor | None] | None = None) -> None:
        """Keeps each training pair's A (``template_points`` evenly spaced rows), turned into its frame, as the
        templates of ``a_input="template"`` (nothing for ``"view"``); with ``template_frame="views"`` also each
        template's :meth:`views_correction` from its ``later_a`` (the identity for a pair without); and whether
        each template's frame found its handle (in its view, or in its view and later ones together)."""
        if self.a_input != "template" or not points_a:
            return
        n = self.template_points_a.shape[1]
        ref = self.template_points_a
        rows = [torch.linspace(0, len(p) - 1, n, device=p.device).round().long() for p in points_a]
        p = torch.stack([pa[r] for pa, r in zip(points_a, rows)]).to(ref.device, ref.dtype)
        f = torch.stack([fa[r] for fa, r in zip(feats_a, rows)]).to(ref.device, ref.dtype)
        with torch.no_grad():
            G, info = self._frame_turn(p, fast=False)
        handle = info["handle"].to(ref.device).clone()
        self.template_points_a = p @ G[:, :3, :3].transpose(1, 2) + G[:, :3, 3][:, None]
        self.template_feats_a = f
        C = torch.eye(4, dtype=ref.dtype, device=ref.device).repeat(len(points_a), 1, 1)
        if self.template_frame == "views":
            for k, more in enumerate(later_a or []):
                if more is not None and len(more) >= n:
                    r = torch.linspace(0, len(more) - 1, n, device=more.device).round().long()
                    C[k], found = self.views_correction(p[k], G[k], more[r].to(ref.device, ref.dtype))
                    handle[k] = handle[k] | found
        self.template_correction = C
        self.template_handle = handle

    def views_correction(self, view: torch.Tensor, G_view: torch.Tensor,
                         later: torch.Tensor) -> tuple[torch.Tensor, bool]:
        """(4, 4) ``G_view · G_views⁻¹``: from a template's frame as its view ``view`` (N, 3) gives it
        (``G_view`` (4, 4), :meth:`turn_of_a`'s) to the frame of the view and ``later`` (K, 3), more of the same A
        in the same placement, together: their frame's axes (a handle hidden in the view shows in the later one)
        about the view's origin, the axis turned to the view's side; the identity when the two together show no
        handle; and whether the two together show one."""
        both = torch.cat([view, later])[None]
        with torch.no_grad():
            normals = local_normals(both, self._config["normals_k"], self._config["normals_pool"])
            F, _, info = revolution_frame(both, normals, levels=self._config["levels"])
        if not bool(info["handle"][0]):
            return torch.eye(4, dtype=G_view.dtype, device=G_view.device), False
        F = F[0].to(G_view.dtype)
        if float(F[2] @ G_view[2, :3]) < 0:  # z (and y) to the view's side of the axis: a half-turn about x
            F = F * torch.tensor([1.0, -1.0, -1.0], dtype=F.dtype, device=F.device)[:, None]
        R_view = G_view[:3, :3]
        # the point G_view puts at the origin (the view's frame origin, or for "keep" its centroid's turn)
        fixed = -(R_view.T @ G_view[:3, 3]) if self.position == "frame" else view.mean(0).to(G_view.dtype)
        G_views = torch.eye(4, dtype=G_view.dtype, device=G_view.device)
        G_views[:3, :3] = F
        G_views[:3, 3] = R_view @ fixed + G_view[:3, 3] - F @ fixed
        C = G_view @ torch.linalg.inv(G_views)
        return C, True

    def _frame_turn(self, points_a: torch.Tensor, fast: bool,
                    view_rules: bool = False) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``view_rules``: the frame's handle rules of a view at prediction (``view_handle_fraction``,
        ``view_hidden_guess``), else :func:`~semcorr.perception.revolution.revolution_frame`'s defaults (training,
        and the templates: the frames their inner model was trained on)."""
        search = dict(FAST_SEARCH) if fast else {"levels": self._config["levels"]}
        if view_rules:
            search.update(handle_fraction=self.view_handle_fraction, hidden_guess=self.view_hidden_guess)
        with torch.no_grad():
            p = points_a.detach()
            normals = local_normals(p, self._config["normals_k"], self._config["normals_pool"])
            F, origin, info = revolution_frame(p, normals, **search)
            G = torch.eye(4, dtype=p.dtype, device=p.device).repeat(p.shape[0], 1, 1)
            G[:, :3, :3] = F
            if self.position == "frame":
                G[:, :3, 3] = -(F @ origin[..., None])[..., 0]
            else:
                mu = p.mean(dim=1)
                G[:, :3, 3] = mu - (F @ mu[..., None])[..., 0]
        return G, info

    def turn_of_a(self, points_a: torch.Tensor) -> torch.Tensor:
        """(B, 4, 4) ``G``: A's points (B, N, 3) turned about their centroid into A's revolution frame
        (``position="frame"``: moved into it, its origin onto the origin)."""
        return self._frame_turn(points_a, fast=self.training and self.train_search == "fast",
                                view_rules=not self.training)[0]

    def turn_of_b(self, points_b: torch.Tensor) -> torch.Tensor:
        """(B, 4, 4) ``H``: B's points (B, M, 3) into B's own revolution frame, as :meth:`turn_of_a` turns A's
        (``b_frame="revolution"``, for a manipulandum that is a vessel with a handle)."""
        return self._frame_turn(points_b, fast=self.training and self.train_search == "fast")[0]

    def nearest_template(self, turned_a: torch.Tensor) -> torch.Tensor:
        """(B,) index of the template nearest each view already in its frame (B, N, 3): the mean distance from
        the view's points to the template's nearest point, each template in its own frame (its correction's
        inverse applied)."""
        C_inv = torch.linalg.inv(self.template_correction)
        templates = self.template_points_a @ C_inv[:, :3, :3].transpose(1, 2) + C_inv[:, :3, 3][:, None]
        d = torch.cdist(turned_a.to(templates.dtype)[:, None], templates[None])
        return d.amin(-1).mean(-1).argmin(-1)  # (B, K, N, T) → (B,)

    def contact_shift(self, template: torch.Tensor, T_template: torch.Tensor, C_inv: torch.Tensor,
                      turned_a: torch.Tensor, points_b: torch.Tensor, shows_handle: torch.Tensor | None = None,
                      extent_quantile: float = 0.02, outside: float = 1.3,
                      handle_side_deg: float = 45.0) -> torch.Tensor:
        """(B, 3) ``s`` of ``anchor="contact"``: from the new view's point that matches the template's contact to the
        template's contact, in the frame. ``template`` (B, T, 3): the template as the inner model saw it, posed by
        it at ``T_template`` (B, 4, 4); ``C_inv`` (B, 4, 4) into the template's own frame; ``turned_a`` (B, N, 3):
        the new view in its frame (origin on the axis, z along it); ``points_b`` (B, M, 3); ``shows_handle`` (B,)
        bool: whether each template's frame found its handle (``None``: all did).

        The contact ``c``: the mean, in the template's frame, of its ``anchor_points`` points nearest B at its pose.
        Its match on the new view: its height at the same fraction between the ends of the view along the axis
        (``extent_quantile`` quantiles) as ``c``'s between the template's; across the axis in ``c``'s direction,
        at its distance from the axis scaled by the ratio of the bodies' radii (the median distances of the points
        from the axis) where ``c`` lies within ``outside`` radii of the template's axis (a rim), and at the same
        distance where it lies beyond, or beyond the body's radius on the handle's side (within ``handle_side_deg``
        of the frame's ``x``, where the template shows its handle): a handle. A handle's loop is sized for a hand,
        so a narrower mug's reaches out about as far; on the bench's mugs the handles' outer edges lie within 2 mm
        of each other from family to family, where the bodies' radii differ by 6 mm. The handle's side counts
        because a peg through the loop meets it from its inner side, 1.2–1.5 radii out, where by its distance alone
        it reads as a rim; a template that shows no handle has its ``x`` guessed from the wall in view, so its side
        tells nothing (a lip tilted to pour can lie within 45° of it) and only the distance counts. Where the
        ``anchor_points`` points lie farther from B on average than ``contact_within`` × the template's radius,
        ``s`` is zero (no contact in view)."""
        posed = template @ T_template[:, :3, :3].transpose(1, 2) + T_template[:, :3, 3][:, None]
        near = torch.cdist(posed, points_b.to(posed.dtype)).amin(-1)  # (B, T)
        gap, idx = near.topk(min(self.anchor_points, near.shape[1]), dim=1, largest=False)
        own = template @ C_inv[:, :3, :3].transpose(1, 2) + C_inv[:, :3, 3][:, None]  # in the template's own frame
        contact = own.gather(1, idx[..., None].expand(-1, -1, 3)).mean(1)  # (B, 3)
        q = torch.tensor([extent_quantile, 1.0 - extent_quantile], dtype=own.dtype, device=own.device)
        lo_t, hi_t = torch.quantile(own[..., 2], q, dim=1)  # (B,) each
        lo_n, hi_n = torch.quantile(turned_a[..., 2].to(own.dtype), q, dim=1)
        r_t = own[..., :2].norm(dim=-1).median(dim=1).values
        r_n = turned_a[..., :2].to(own.dtype).norm(dim=-1).median(dim=1).values
        eps = 1e-9
        fraction = (contact[:, 2] - lo_t) / (hi_t - lo_t).clamp_min(eps)
        rho = contact[:, :2].norm(dim=-1)
        # near the body scaled with it (a rim); beyond, or beyond the body beside the handle, as far from the axis
        beside = contact[:, 0] > rho * math.cos(math.radians(handle_side_deg))
        if shows_handle is not None:
            beside = beside & shows_handle.to(beside.device)
        handle = (rho > outside * r_t) | (beside & (rho > r_t))
        rho_n = torch.where(handle, rho, rho * r_n / r_t.clamp_min(eps))
        match = torch.cat([contact[:, :2] * (rho_n / rho.clamp_min(eps))[:, None],
                           (lo_n + fraction * (hi_n - lo_n))[:, None]], dim=1)
        # no contact in view (farther from B than contact_within radii): carried over at the origin, no shift
        touching = gap.mean(1) <= self.contact_within * r_t
        return torch.where(touching[:, None], contact - match, torch.zeros_like(match)).to(turned_a.dtype)

    @staticmethod
    def consensus_template(virtual_a: torch.Tensor) -> torch.Tensor:
        """(B,) for ``template_choice="consensus"``: the template whose pose puts A's points (``virtual_a``
        (B, K, N, 3): where each of the K templates' poses takes them) nearest where the others' put them, the
        least sum of the mean point distances to the others (the medoid of the K poses)."""
        d = (virtual_a[:, :, None] - virtual_a[:, None]).norm(dim=-1).mean(-1)  # (B, K, K)
        return d.sum(-1).argmin(-1)

    def _from_template(self, k: torch.Tensor, G: torch.Tensor, turned_a: torch.Tensor, points_a: torch.Tensor,
                       points_b: torch.Tensor, feats_b: torch.Tensor) -> CrossPoseOutput:
        """The prediction from template ``k`` (B,) per view: the inner model on the template and B, its pose
        carried over to A (its correction ``C``, the contact's shift ``S``, then A's turn ``G`` (B, 4, 4));
        ``turned_a`` (B, N, 3) is ``points_a`` (B, N, 3) turned by ``G``."""
        R, t = G[:, :3, :3], G[:, :3, 3]
        ta, tf = self.template_points_a[k].to(points_a.dtype), self.template_feats_a[k].to(feats_b.dtype)
        out = self.inner(ta, tf, points_b, feats_b)
        C = self.template_correction[k].to(points_a.dtype)
        C_inv = torch.linalg.inv(C)
        S = torch.eye(4, dtype=points_a.dtype, device=points_a.device).repeat(len(k), 1, 1)
        if self.anchor == "contact":
            S[:, :3, 3] = self.contact_shift(ta, out.T_pred, C_inv, turned_a, points_b, self.template_handle[k])
        T_pred = out.T_pred @ C @ S @ G
        # where A's own points go is where the template's pose carries them
        virtual_a = points_a @ T_pred[:, :3, :3].transpose(1, 2) + T_pred[:, :3, 3][:, None]
        # the inner model's Ṽ^B is on the template as it saw it: C⁻¹ into its own frame, S⁻¹, then G⁻¹
        virtual_b = out.virtual_b @ C_inv[:, :3, :3].transpose(1, 2) + C_inv[:, :3, 3][:, None]
        virtual_b = virtual_b - S[:, :3, 3][:, None]
        return CrossPoseOutput(T_pred=T_pred, virtual_a=virtual_a, virtual_b=(virtual_b - t[:, None]) @ R,
                               weights_a=None, weights_b=out.weights_b)

    def _from_consensus(self, G: torch.Tensor, turned_a: torch.Tensor, points_a: torch.Tensor,
                        points_b: torch.Tensor, feats_b: torch.Tensor) -> CrossPoseOutput:
        """``template_choice="consensus"``: every one of the K templates carried over to every view, as one batch
        of B·K inner passes; per view the prediction of :meth:`consensus_template`'s choice."""
        B, K = len(points_a), len(self.template_points_a)
        rep = lambda x: x.repeat_interleave(K, 0)  # noqa: E731 — row b·K + k: view b, template k
        k = torch.arange(K, device=points_a.device).repeat(B)
        out = self._from_template(k, rep(G), rep(turned_a), rep(points_a), rep(points_b), rep(feats_b))
        pick = self.consensus_template(out.virtual_a.unflatten(0, (B, K)))  # (B,)
        rows = torch.arange(B, device=points_a.device) * K + pick

        def chosen(x: torch.Tensor | None) -> torch.Tensor | None:
            return None if x is None else x[rows]

        return CrossPoseOutput(T_pred=chosen(out.T_pred), virtual_a=chosen(out.virtual_a),
                               virtual_b=chosen(out.virtual_b), weights_a=None, weights_b=chosen(out.weights_b))

    def forward(self, points_a: torch.Tensor, feats_a: torch.Tensor, points_b: torch.Tensor,
                feats_b: torch.Tensor) -> CrossPoseOutput:
        """See :class:`~semcorr.contracts.model.CrossPoseModel`."""
        _check_inputs("RevolutionFrameModel", self.feature_dim, points_a, feats_a, points_b, feats_b)
        if self.b_frame == "world":
            return self._forward_a(points_a, feats_a, points_b, feats_b)
        # B in its own frame too: the prediction there, ``T = H⁻¹ T_H``; where A goes back by ``H⁻¹`` (Ṽ^B is
        # in A's frame, unchanged)
        H = self.turn_of_b(points_b).to(points_b.dtype)
        H_inv = invert_transform(H)
        out = self._forward_a(points_a, feats_a, transform_points(H, points_b), feats_b)
        return CrossPoseOutput(T_pred=H_inv @ out.T_pred, virtual_a=transform_points(H_inv, out.virtual_a),
                               virtual_b=out.virtual_b, weights_a=out.weights_a, weights_b=out.weights_b)

    def _forward_a(self, points_a: torch.Tensor, feats_a: torch.Tensor, points_b: torch.Tensor,
                   feats_b: torch.Tensor) -> CrossPoseOutput:
        """The prediction with A turned into its frame and B as given (B, N, 3) / (B, M, 3)."""
        G = self.turn_of_a(points_a).to(points_a.dtype)
        R, t = G[:, :3, :3], G[:, :3, 3]
        turned_a = points_a @ R.transpose(1, 2) + t[:, None]
        if not self.training and self.a_input == "template" and len(self.template_points_a):
            if self.template_choice == "nearest" or len(self.template_points_a) == 1:
                return self._from_template(self.nearest_template(turned_a), G, turned_a, points_a, points_b, feats_b)
            return self._from_consensus(G, turned_a, points_a, points_b, feats_b)
        out = self.inner(turned_a, feats_a, points_b, feats_b)
        virtual_b = (out.virtual_b - t[:, None]) @ R  # G⁻¹: back into A's given frame
        return CrossPoseOutput(T_pred=out.T_pred @ G, virtual_a=out.virtual_a, virtual_b=virtual_b,
                               weights_a=out.weights_a, weights_b=out.weights_b)

