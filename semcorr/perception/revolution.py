"""The axis of a surface of revolution (a mug's body, a bottle, a bowl) from one partial view, and a frame on it.

Every normal line of a surface of revolution lies in a plane through its axis: the rotation about the axis
moves each surface point along the surface, so its velocity ``d × (p − a)`` is perpendicular to the normal
``n`` there. For the axis written as ``x = (d, c)`` with ``c = a × d`` that is one linear equation per point,

    d · (p × n) + c · n = 0,

so for each direction ``d`` the offset ``c ⟂ d`` is a small least-squares problem, scored with a robust loss
so that points of other shapes (a handle) stop counting, and the direction is searched (a half-sphere grid,
then finer cones). Unlike the direction the normals are most nearly perpendicular to, it uses where the
normals are, not only where they point: a narrow arc of a wall, or the rim and a bottom in view, still fix
the axis when the view spans some height. The fit is translation-equivariant and rotation-equivariant to the
search's finest step; the axis's sign is not fixed by it (see :func:`revolution_frame`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

__all__ = ["AxisFit", "axis_of_revolution", "revolution_frame"]


@dataclass
class AxisFit:
    """An axis fitted to a batch of clouds.

    ``direction`` (B, 3): unit direction (its sign is arbitrary). ``point`` (B, 3): the axis's point nearest
    the cloud's centroid. ``radius`` (B, N): each point's distance from the axis. ``residual`` (B, N): each
    point's ``|d · (p × n) + c · n|`` (metres: the distance from the axis times the sine of the angle by which
    the normal leaves the plane through the axis). ``weight`` (B, N): the robust weights of the last solve,
    1 for points the axis explains, near 0 for those it does not."""

    direction: torch.Tensor
    point: torch.Tensor
    radius: torch.Tensor
    residual: torch.Tensor
    weight: torch.Tensor


def _sphere_directions(count: int, dtype, device) -> torch.Tensor:
    """(count, 3) unit directions spread evenly over the upper half sphere (a Fibonacci lattice)."""
    i = torch.arange(count, dtype=dtype, device=device) + 0.5
    z = 1.0 - i / count  # (0, 1]
    phi = i * torch.pi * (3.0 - 5.0 ** 0.5)
    s = (1.0 - z * z).clamp_min(0).sqrt()
    return torch.stack([s * phi.cos(), s * phi.sin(), z], -1)


def _cone_directions(centre: torch.Tensor, radius_rad: float, count: int) -> torch.Tensor:
    """(B, count + 1, 3): ``centre`` (B, 3) and ``count`` directions spread within ``radius_rad`` of it."""
    i = torch.arange(count, dtype=centre.dtype, device=centre.device) + 0.5
    rho = radius_rad * (i / count).sqrt()
    phi = i * torch.pi * (3.0 - 5.0 ** 0.5)
    u = _perpendicular(centre)
    v = torch.cross(centre, u, dim=-1)
    off = rho.tan()[None, :, None] * (phi.cos()[None, :, None] * u[:, None] + phi.sin()[None, :, None] * v[:, None])
    dirs = torch.nn.functional.normalize(centre[:, None] + off, dim=-1)
    return torch.cat([centre[:, None], dirs], 1)


def _perpendicular(d: torch.Tensor) -> torch.Tensor:
    """(…, 3) a unit vector perpendicular to each unit ``d`` (…, 3)."""
    e = torch.zeros_like(d)
    e[..., 0] = 1.0
    alt = torch.zeros_like(d)
    alt[..., 1] = 1.0
    e = torch.where((d[..., :1].abs() < 0.9), e, alt)
    return torch.nn.functional.normalize(e - (e * d).sum(-1, keepdim=True) * d, dim=-1)


def _robust_costs(m: torch.Tensor, n: torch.Tensor, prior: torch.Tensor, dirs: torch.Tensor, sigma: torch.Tensor,
                  iters: int, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """For every candidate direction ``dirs`` (B, D, 3): the axis's offset ``c ⟂ d`` that best explains the
    points (Cauchy-weighted least squares, ``iters`` re-weightings) and its robust cost. ``m`` = q × n and ``n``
    (B, N, 3), ``prior`` (B, N), ``sigma`` (B,). Returns (B, D) costs and (B, D, 3) offsets c."""
    u = _perpendicular(dirs)
    v = torch.cross(dirs, u, dim=-1)
    r0 = torch.einsum("bdk,bnk->bdn", dirs, m)  # d · (q × n)
    U, V = torch.einsum("bdk,bnk->bdn", u, n), torch.einsum("bdk,bnk->bdn", v, n)
    s = sigma[:, None, None]
    w = prior[:, None].expand_as(r0)
    for _ in range(iters + 1):
        # minimise Σ w (r0 + α U + β V)² over (α, β)
        a11, a12, a22 = (w * U * U).sum(-1), (w * U * V).sum(-1), (w * V * V).sum(-1)
        b1, b2 = -(w * U * r0).sum(-1), -(w * V * r0).sum(-1)
        det = (a11 * a22 - a12 * a12).clamp_min(eps * (a11 + a22).clamp_min(eps) ** 2)
        alpha, beta = (a22 * b1 - a12 * b2) / det, (a11 * b2 - a12 * b1) / det
        r = r0 + alpha[..., None] * U + beta[..., None] * V
        w = prior[:, None] / (1.0 + (r / s) ** 2)
    cost = (prior[:, None] * torch.log1p((r / s) ** 2)).sum(-1)
    return cost, alpha[..., None] * u + beta[..., None] * v


def axis_of_revolution(points: torch.Tensor, normals: torch.Tensor, weights: torch.Tensor | None = None, *,
                       scale: float = 0.1, grid: int = 1024, grid_points: int = 128, levels: int = 10, cone: int = 48,
                       iters: int = 6, max_points: int = 512, eps: float = 1e-9) -> AxisFit:
    """The axis of revolution best explaining the normals of ``points``.

    ``points``, ``normals``: (B, N, 3), the normals of either sign; ``weights`` (B, N) optional prior weights
    (0 leaves a point out). The residual ``d · (q × n) + c · n`` is scored with a Cauchy loss of scale
    ``scale`` × the cloud's RMS distance from its centroid, so a handle's points, whose normal lines meet the
    handle's own axis, stop counting. ``c`` is kept perpendicular to ``d`` in the solve: a rotation, not a
    screw, whose pitch would let a cylinder's wall be explained by a slide along it for any direction.

    The search: ``grid`` directions of a half sphere scored by the robust cost on ``grid_points`` of the points
    (each direction's ``c`` by re-weighted least-squares solves), then ``levels`` ever finer cones of ``cone``
    directions around the best on ``max_points`` of them (``iters`` re-weightings); subsets are evenly spaced
    rows. The radii, residuals and weights are given for all the points. Translation-equivariant, and
    rotation-equivariant to the finest cone's spacing (about 0.0001° with 10 levels) where one minimum is
    clearly the best; computed in float64. Degenerate clouds (a plane, a sphere) give one of their many axes,
    never NaN."""
    if points.dim() != 3 or points.shape[-1] != 3 or normals.shape != points.shape:
        raise ValueError(f"axis_of_revolution: points and normals must both be (B, N, 3), got "
                         f"{tuple(points.shape)} and {tuple(normals.shape)}")
    if points.shape[1] < 6:
        raise ValueError(f"axis_of_revolution: needs at least 6 points to fix an axis, got {points.shape[1]}")
    if levels < 1 or grid < 1 or grid_points < 6:
        raise ValueError(f"axis_of_revolution: levels and grid must be >= 1 and grid_points >= 6, got {levels}, "
                         f"{grid} and {grid_points}")
    dtype = points.dtype
    p = points.detach().double()
    n = torch.nn.functional.normalize(normals.detach().double(), dim=-1, eps=eps)
    prior = torch.ones(p.shape[:2], dtype=p.dtype, device=p.device) if weights is None else weights.detach().double()
    centroid = (prior[..., None] * p).sum(1) / prior.sum(1, keepdim=True).clamp_min(eps)
    q = p - centroid[:, None]  # centred: the same solve for every translation
    rms = ((prior * (q * q).sum(-1)).sum(1) / prior.sum(1).clamp_min(eps)).sqrt()
    sigma = (scale * rms).clamp_min(eps)
    m = torch.cross(q, n, dim=-1)
    B = p.shape[0]
    batch = torch.arange(B, device=p.device)

    def subset(count: int):
        rows = torch.arange(p.shape[1], device=p.device)
        if p.shape[1] > count:
            rows = torch.linspace(0, p.shape[1] - 1, count, device=p.device).round().long()
        return m[:, rows], n[:, rows], prior[:, rows]

    dirs = _sphere_directions(grid, p.dtype, p.device)[None].expand(B, grid, 3)
    cost, _ = _robust_costs(*subset(grid_points), dirs, sigma, max(1, iters // 2), eps)
    best = dirs[batch, cost.argmin(1)]
    fit_rows = subset(max_points)
    radius = 1.5 * (2.0 * torch.pi / grid) ** 0.5  # 1.5 x the grid's spacing (radians)
    for _ in range(levels):
        dirs = _cone_directions(best, radius, cone)
        radius *= 1.5 * (torch.pi / cone) ** 0.5  # 1.5 x this cone's spacing
        cost, offsets = _robust_costs(*fit_rows, dirs, sigma, iters, eps)
        k = cost.argmin(1)
        best = dirs[batch, k]
        c = offsets[batch, k]
    d = best
    r = (m * d[:, None]).sum(-1) + (n * c[:, None]).sum(-1)
    weight = prior / (1.0 + (r / sigma[:, None]) ** 2)
    a = torch.cross(d, c, dim=-1)  # the axis's point nearest the centroid (c = a × d, a ⟂ d)
    rel = q - a[:, None]
    radius_pts = (rel - (rel * d[:, None]).sum(-1, keepdim=True) * d[:, None]).norm(dim=-1)
    return AxisFit(direction=d.to(dtype), point=(a + centroid).to(dtype), radius=radius_pts.to(dtype),
                   residual=r.abs().to(dtype), weight=weight.to(dtype))


def _weighted_median(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """(B,) median of x (B, N) over the points with w > 0."""
    big = torch.where(w > 0, x, torch.full_like(x, float("inf")))
    k = (w > 0).sum(1).clamp_min(1)
    srt = big.sort(dim=1).values
    return srt.gather(1, ((k - 1) // 2)[:, None])[:, 0]


def revolution_frame(points: torch.Tensor, normals: torch.Tensor, *, outside: float = 1.3, near_axis: float = 0.5,
                     far_side: float = 0.3, min_points: int = 3, handle_fraction: float = 0.02, levels: int = 10,
                     grid: int = 1024, grid_points: int = 128, extent_quantile: float = 0.02,
                     hidden_guess: Literal["wall", "near_wall"] = "wall", eps: float = 1e-9
                     ) -> tuple[torch.Tensor, torch.Tensor, dict[str, torch.Tensor]]:
    """A frame on a vessel with a handle from one view: rows (B, 3, 3) ``x`` (towards the handle), ``y``,
    ``z`` (the axis, from the bottom towards the opening), and its origin (B, 3): the axis's point halfway
    between the cloud's ends along the axis (its ``extent_quantile`` and ``1 - extent_quantile`` quantiles of
    height, so a few stray points do not move it). A view of a vessel from above its rim shows both the rim
    and the wall's lower edge, so the origin stays at about the same place on the vessel from view to view,
    where the centroid of the points in view moves towards the side that is seen.

    The axis is :func:`axis_of_revolution`'s (``levels``, ``grid``, ``grid_points``: its search's). The body's radius
    is the median distance from the axis of its wall (the points the axis explains whose normals are more
    across the axis than along it). The handle's points are those farther from the axis than ``outside`` ×
    that radius that the axis does not explain (their weight in the fit under half the largest), at least
    ``handle_fraction`` of the points (and ``min_points``); ``x`` is their mean direction from the axis. The
    axis's sign, from two cues of a vessel seen from one side:

    * the far side: the wall behind the axis (as seen from the wall's mean direction around it) is in view
      only through the opening, so wall points there (``far_side``: their direction from the axis against
      the mean direction, cosine below minus this) lie at the opening's end;
    * the bottom: points near the axis (closer than ``near_axis`` × the radius: the bottom, or the floor
      inside) lie at the bottom's end (the opening has none).

    The far side decides where it is in view, else the bottom. Either cue may be out of view (a view from the
    side); ``info`` says which were found (``handle``, ``far_side``, ``bottom``, ``signed``: (B,) bool), with
    ``radius`` (B,) and ``fit``. Without a handle in view ``x`` points away from the wall that is in view (a
    handle hides only behind the body): ``hidden_guess="wall"``, the mean direction of all the body's wall in
    view; ``"near_wall"``, of the outer wall on the camera's side of the axis alone (the inside seen through the
    opening, whose extent depends on how the rim hides it, left out; the whole wall where fewer than
    ``min_points`` lie there). Without a sign cue ``z`` is kept as the fit gave it. Rotation- and
    translation-equivariant where the sign's cues are found (to :func:`axis_of_revolution`'s precision)."""
    if not 0.0 <= extent_quantile < 0.5:
        raise ValueError(f"revolution_frame: extent_quantile must be in [0, 0.5), got {extent_quantile}")
    if hidden_guess not in ("wall", "near_wall"):
        raise ValueError(f"revolution_frame: hidden_guess must be 'wall' or 'near_wall', got {hidden_guess!r}")
    fit = axis_of_revolution(points, normals, levels=levels, grid=grid, grid_points=grid_points, eps=eps)
    d = fit.direction.double()
    p = points.detach().double()
    n = torch.nn.functional.normalize(normals.detach().double(), dim=-1, eps=eps)
    rel = p - fit.point.double()[:, None]
    h = (rel * d[:, None]).sum(-1)  # (B, N) height along the axis
    radial = rel - h[..., None] * d[:, None]
    r = fit.radius.double()
    u = torch.nn.functional.normalize(radial, dim=-1, eps=eps)
    wall = (fit.weight > 0.5 * fit.weight.amax(1, keepdim=True)) & ((n * d[:, None]).sum(-1).abs() < 0.5)
    all_points = torch.ones_like(r)
    body_r = torch.where(wall.sum(1) >= min_points, _weighted_median(r, wall.double()),
                         _weighted_median(r, all_points))
    # the handle: far from the axis and not explained by it (a tilted axis puts a wall's far end farther out,
    # but its normals still meet the axis), and enough points to be a part, not a few stray ones
    handle = (r > outside * body_r[:, None]) & (fit.weight < 0.5 * fit.weight.amax(1, keepdim=True))
    has_handle = handle.sum(1) >= max(min_points, int(handle_fraction * r.shape[1]))
    x_handle = (u * handle[..., None]).sum(1)
    h_mid = 0.5 * (h.amax(1) + h.amin(1))
    near = r < near_axis * body_r[:, None]
    body_wall = wall & ~handle & ~near
    facing = torch.nn.functional.normalize((u * body_wall[..., None]).sum(1), dim=-1, eps=eps)
    # no handle in view: it is behind the body, opposite the side of the wall that is in view ("near_wall": the
    # outer wall towards the camera alone, the inside seen through the opening left out)
    towards = facing
    if hidden_guess == "near_wall":
        near_wall = body_wall & ((u * facing[:, None]).sum(-1) > 0)
        outer = torch.nn.functional.normalize((u * near_wall[..., None]).sum(1), dim=-1, eps=eps)
        towards = torch.where((near_wall.sum(1) >= min_points)[:, None], outer, facing)
    x = torch.where(has_handle[:, None], x_handle, -towards)
    far = body_wall & ((u * facing[:, None]).sum(-1) < -far_side)
    has_far, has_bottom = far.sum(1) >= min_points, near.sum(1) >= min_points
    h_far = (h * far).sum(1) / far.sum(1).clamp_min(1)
    h_near = (h * near).sum(1) / near.sum(1).clamp_min(1)
    flip = torch.where(has_far, h_far < h_mid, has_bottom & (h_near > h_mid))
    z = torch.where(flip[:, None], -d, d)
    x = torch.nn.functional.normalize(x - (x * z).sum(-1, keepdim=True) * z, dim=-1, eps=eps)
    y = torch.cross(z, x, dim=-1)
    frame = torch.stack([x, y, z], dim=1).to(points.dtype)
    ends = torch.quantile(h, torch.tensor([extent_quantile, 1.0 - extent_quantile], dtype=h.dtype, device=h.device),
                          dim=1)  # (2, B)
    origin = fit.point.double() + 0.5 * (ends[0] + ends[1])[:, None] * d
    info = {"handle": has_handle, "far_side": has_far, "bottom": has_bottom, "signed": has_far | has_bottom,
            "radius": body_r.to(points.dtype), "fit": fit}
    return frame, origin.to(points.dtype), info
