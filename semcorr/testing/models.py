"""Behavioural contract checks for ``semcorr.models`` plugins (any :class:`CrossPoseModel`)."""

from __future__ import annotations

import copy
import json

import torch

from semcorr.contracts.model import CrossPoseModel, CrossPoseOutput
from semcorr.geometry import geodesic_distance, make_transform, transform_points


def _assert(cond: bool, msg: str) -> None:
    if not cond:
        raise AssertionError(msg)


def check_model(model: CrossPoseModel, batch: int = 2, n_a: int = 32, n_b: int = 24, seed: int = 0) -> None:
    """Check a cross-pose model on small random input with the instance's ``feature_dim``.

    Checks: ``config()`` is JSON-serialisable and holds ``feature_dim``; ``forward`` returns a
    :class:`CrossPoseOutput` with the documented shapes; ``T_pred`` is finite, rigid and proper; weights,
    when given, are finite and non-negative; a loss on the outputs back-propagates finite gradients into
    the parameters; eval-mode forward is deterministic. Translation equivariance is not required here; a
    class that declares ``se3_equivariant`` is checked for it (:func:`check_se3_equivariance`).
    Raises ``AssertionError`` describing the first broken rule.
    """
    name = type(model).__qualname__
    C = model.feature_dim
    cfg = model.config()
    try:
        json.dumps(cfg)
    except TypeError as exc:
        raise AssertionError(f"{name}.config() is not JSON-serialisable: {exc}") from exc
    _assert(cfg.get("feature_dim") == C, f"{name}.config() must contain feature_dim={C}, got {cfg.get('feature_dim')!r}")

    g = torch.Generator().manual_seed(seed)
    param = next(iter(model.parameters()), None)
    device = param.device if param is not None else torch.device("cpu")
    pa = (torch.randn(batch, n_a, 3, generator=g) * 0.05).to(device)
    pb = (torch.randn(batch, n_b, 3, generator=g) * 0.05 + 0.1).to(device)
    fa = torch.nn.functional.normalize(torch.randn(batch, n_a, C, generator=g), dim=-1).to(device)
    fb = torch.nn.functional.normalize(torch.randn(batch, n_b, C, generator=g), dim=-1).to(device)

    model.train()
    out = model(pa, fa, pb, fb)
    _assert(isinstance(out, CrossPoseOutput), f"{name}.forward must return CrossPoseOutput, got {type(out).__name__}")
    shapes = {"T_pred": (batch, 4, 4), "virtual_a": (batch, n_a, 3), "virtual_b": (batch, n_b, 3)}
    for field, shape in shapes.items():
        value = getattr(out, field)
        _assert(tuple(value.shape) == shape, f"{name}: {field} has shape {tuple(value.shape)}, expected {shape}")
        _assert(bool(torch.isfinite(value).all()), f"{name}: {field} is not finite")
    for field, n in (("weights_a", n_a), ("weights_b", n_b)):
        w = getattr(out, field)
        if w is not None:
            _assert(tuple(w.shape) == (batch, n), f"{name}: {field} has shape {tuple(w.shape)}, expected {(batch, n)}")
            _assert(bool(torch.isfinite(w).all() and (w >= 0).all()), f"{name}: {field} must be finite and >= 0")
    T = out.T_pred.detach().double()
    R = T[:, :3, :3]
    eye = torch.eye(3, dtype=T.dtype, device=T.device)
    ortho = (R.transpose(1, 2) @ R - eye).abs().max().item()
    _assert(ortho < 1e-4, f"{name}: T_pred rotation is not orthonormal (max |R^T R - I| = {ortho:.2e})")
    det = torch.linalg.det(R)
    _assert(bool(((det - 1).abs() < 1e-4).all()), f"{name}: T_pred rotation is not proper (det = {det.tolist()})")
    bottom = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=T.dtype, device=T.device)
    _assert(bool(torch.allclose(T[:, 3, :], bottom.expand(batch, 4))), f"{name}: T_pred last row must be [0, 0, 0, 1]")

    model.zero_grad(set_to_none=True)
    loss = out.T_pred[:, :3, 3].square().sum() + out.virtual_a.square().mean() + out.virtual_b.square().mean()
    loss = loss + out.T_pred[:, :3, :3].sum() * 1e-3
    _assert(loss.requires_grad, f"{name}: no gradient reaches the parameters (outputs do not depend on them)")
    loss.backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    _assert(len(grads) > 0, f"{name} has no trainable parameters")
    reached = [gr for gr in grads if gr is not None]
    _assert(len(reached) > 0, f"{name}: no gradient reached any parameter")
    _assert(all(bool(torch.isfinite(gr).all()) for gr in reached), f"{name}: non-finite gradients")
    _assert(any(bool(gr.abs().sum() > 0) for gr in reached), f"{name}: all gradients are zero")
    model.zero_grad(set_to_none=True)

    model.eval()
    with torch.no_grad():
        t1 = model(pa, fa, pb, fb).T_pred
        t2 = model(pa, fa, pb, fb).T_pred
    _assert(bool(torch.allclose(t1, t2, atol=1e-5)), f"{name}: eval-mode forward is not deterministic")
    model.train()
    if getattr(type(model), "se3_equivariant", False):
        check_se3_equivariance(model, pa, fa, pb, fb, seed=seed)
    check_prediction_kwargs(model)


def check_prediction_kwargs(model: CrossPoseModel) -> None:
    """A class's ``prediction_kwargs`` are init arguments that ``set_prediction_kwargs`` sets on a built model
    (its ``config()`` then gives the same value back), and no other key is taken."""
    import inspect

    name = type(model).__qualname__
    names = tuple(getattr(type(model), "prediction_kwargs", ()))
    params = inspect.signature(type(model).__init__).parameters
    for key in names:
        _assert(key in params and params[key].default is not inspect.Parameter.empty,
                f"{name}.prediction_kwargs names {key!r}, which is not a keyword argument of its __init__")
        value = model.config().get(key, params[key].default)
        model.set_prediction_kwargs(**{key: value})
        _assert(model.config().get(key, params[key].default) == value,
                f"{name}.set_prediction_kwargs({key}={value!r}) changed its config to {model.config().get(key)!r}")
    try:
        model.set_prediction_kwargs(not_a_prediction_kwarg=1)
    except ValueError:
        return
    raise AssertionError(f"{name}.set_prediction_kwargs accepted an unknown key")


def _random_rigid(batch: int, g: torch.Generator, dtype: torch.dtype) -> torch.Tensor:
    """(B, 4, 4) random proper rigid transforms (rotation from a QR decomposition, translation ~0.1 m)."""
    q, r = torch.linalg.qr(torch.randn(batch, 3, 3, generator=g, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r, dim1=-2, dim2=-1)).unsqueeze(-2)
    q[:, :, 0] *= torch.sign(torch.linalg.det(q)).unsqueeze(-1)  # det +1
    return make_transform(q, torch.randn(batch, 3, generator=g, dtype=torch.float64) * 0.1).to(dtype)


def check_se3_equivariance(model: CrossPoseModel, pa: torch.Tensor, fa: torch.Tensor, pb: torch.Tensor,
                           fb: torch.Tensor, seed: int = 0) -> None:
    """The promise of ``se3_equivariant`` on inputs (B, N, 3)/(B, N, C)/(B, M, 3)/(B, M, C): for random rigid
    G, ``T(G·A, B) = T(A, B)·G⁻¹`` and ``T(A, G·B) = G·T(A, B)``, in eval mode, to 1e-6 rad and 1e-7 m in
    float64 (a copy of the model in double precision; 1e-3 rad and 1e-4 m in the model's own precision when it
    cannot be converted). ``AssertionError`` naming the broken relation."""
    name = type(model).__qualname__
    try:
        m = copy.deepcopy(model).double().eval()
        dtype, tol = torch.float64, (1e-6, 1e-7)
    except (RuntimeError, TypeError):
        m = copy.deepcopy(model).eval()
        dtype, tol = pa.dtype, (1e-3, 1e-4)
    pa, fa, pb, fb = (x.to(dtype) for x in (pa, fa, pb, fb))
    G = _random_rigid(pa.shape[0], torch.Generator().manual_seed(seed + 1), dtype).to(pa.device)
    with torch.no_grad():
        T = m(pa, fa, pb, fb).T_pred
        cases = {"T(G·A, B) = T(A, B)·G⁻¹": (m(transform_points(G, pa), fa, pb, fb).T_pred, T @ torch.linalg.inv(G)),
                 "T(A, G·B) = G·T(A, B)": (m(pa, fa, transform_points(G, pb), fb).T_pred, G @ T)}
    for relation, (got, want) in cases.items():
        rot = float(geodesic_distance(got[:, :3, :3], want[:, :3, :3]).max())
        shift = float((got[:, :3, 3] - want[:, :3, 3]).norm(dim=-1).max())
        _assert(rot <= tol[0] and shift <= tol[1],
                f"{name} declares se3_equivariant but {relation} is off by {rot:.2e} rad and {shift:.2e} m "
                f"(allowed {tol[0]:g} rad, {tol[1]:g} m)")
