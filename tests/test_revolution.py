"""``semcorr.perception.revolution``: a vessel's axis of revolution, its sign and its handle from one view."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from semcorr.geometry import local_normals
from semcorr.perception.revolution import axis_of_revolution, revolution_frame
from vessels import (HEIGHT, R_OUT, hidden_handle_view_with_part_of_the_inside_lost, in_camera,
                     peeking_handle_view, vessel_view)


def _fit_frame(points: np.ndarray, **kw):
    p = torch.as_tensor(points, dtype=torch.float64)[None]
    return revolution_frame(p, local_normals(p, 16, len(points)), **kw)


def _line_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(min(1.0, abs(float(a @ b) / np.linalg.norm(a) / np.linalg.norm(b))))))


@pytest.mark.parametrize("elevation", [-60.0, -20.0, 0.0, 20.0, 60.0, 85.0])
def test_the_axis_is_found_from_any_side(elevation):
    """The axis from the normal lines: within 3° from below, from the side (a half cylinder and the handle) and
    from above (the inside through the opening); the fitted point on the axis, the body's radius."""
    e = np.radians(elevation)
    pts, R, t = in_camera(vessel_view(np.array([np.cos(e) * np.cos(0.7), np.cos(e) * np.sin(0.7), np.sin(e)])), 1)
    p = torch.as_tensor(pts)[None]
    fit = axis_of_revolution(p, local_normals(p, 16, len(pts)))
    assert _line_deg(fit.direction[0].numpy(), R[:, 2]) < 3.0
    # the fitted point lies on the true axis (the camera-frame line through t along R z)
    off = fit.point[0].numpy() - t
    assert np.linalg.norm(off - (off @ R[:, 2]) * R[:, 2]) < 0.004
    body = fit.radius[0][fit.weight[0] > 0.5].median()
    assert abs(float(body) - R_OUT) < 0.006


def test_the_fit_turns_and_moves_with_the_points():
    """Rotation- and translation-equivariant up to the axis's sign, to the finest search's spacing."""
    pts = vessel_view(np.array([0.6, 0.3, 0.5]))
    p = torch.as_tensor(pts)[None]
    nrm = local_normals(p, 16, len(pts))
    fit = axis_of_revolution(p, nrm)
    for seed in range(3):
        R = torch.as_tensor(Rotation.random(random_state=10 + seed).as_matrix())
        t = torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64)
        moved = axis_of_revolution(p @ R.T + t, nrm @ R.T)
        assert _line_deg(moved.direction[0].numpy(), (R @ fit.direction[0]).numpy()) < 0.05
        off = (moved.point[0] - (R @ fit.point[0] + t)).numpy()
        d = moved.direction[0].numpy()
        assert np.linalg.norm(off - (off @ d) * d) < 1e-4  # the same line
        torch.testing.assert_close(moved.weight, fit.weight, atol=1e-3, rtol=0)


def test_the_handle_stops_counting():
    """The handle's points, whose normal lines meet the handle's own axis, get small weights."""
    pts = vessel_view(np.array([1.0, 0.0, 0.3]))
    p = torch.as_tensor(pts)[None]
    fit = axis_of_revolution(p, local_normals(p, 16, len(pts)))
    on_handle = torch.as_tensor(pts[:, 0] > R_OUT + 0.01)
    assert on_handle.sum() > 10
    assert fit.weight[0][on_handle].median() < 0.3 < fit.weight[0][~on_handle].median()


@pytest.mark.parametrize("view,cue", [((0.5, 0.4, 0.7), "far_side"), ((0.6, 0.2, -0.6), "bottom")])
def test_the_frame_points_to_the_opening_and_the_handle(view, cue):
    """Seen from above (the far wall inside) or from below (the bottom): z from the bottom to the opening, x
    towards the handle, in whatever pose the camera sees the vessel."""
    pts, R, _ = in_camera(vessel_view(np.array(view)), 2)
    frame, origin, info = _fit_frame(pts)
    in_body = frame[0].numpy() @ R  # rows: the frame's axes in the body frame
    assert bool(info[cue][0]) and bool(info["signed"][0]) and bool(info["handle"][0])
    assert in_body[2, 2] > np.cos(np.radians(4.0))
    assert in_body[0, 0] > np.cos(np.radians(12.0))
    np.testing.assert_allclose(frame[0].numpy() @ frame[0].numpy().T, np.eye(3), atol=1e-9)
    assert np.linalg.det(frame[0].numpy()) == pytest.approx(1.0)
    assert abs(float(info["radius"][0]) - R_OUT) < 0.006


def test_missing_cues_are_reported_and_a_hidden_handle_is_behind_the_body():
    """From the side with the handle out of view (behind the body: the camera looks from -x): no sign cue
    and no handle, and the frame says so; x points away from the wall in view, where a hidden handle is."""
    pts, R, _ = in_camera(vessel_view(np.array([-1.0, 0.0, 0.0]), handle=False), 3)
    frame, _, info = _fit_frame(pts)
    assert not bool(info["handle"][0]) and not bool(info["signed"][0])
    assert not bool(info["far_side"][0]) and not bool(info["bottom"][0])
    in_body = frame[0].numpy() @ R
    assert in_body[0, 0] > np.cos(np.radians(10.0))


def test_a_handle_that_only_peeks_out_beside_the_body_counts_at_one_percent():
    """``handle_fraction=0.01``: the five points of a handle nearly behind the body are a handle, and x points to
    it; at the default two percent they are not, nor two of them at one percent (stray points)."""
    pts, R = peeking_handle_view()
    frame, _, info = _fit_frame(pts, handle_fraction=0.01)
    assert bool(info["handle"][0])
    assert (frame[0].numpy() @ R)[0, 0] > np.cos(np.radians(15.0))
    assert not bool(_fit_frame(pts)[2]["handle"][0])
    assert not bool(_fit_frame(pts[:-3], handle_fraction=0.01)[2]["handle"][0])


def test_the_near_wall_guess_of_a_hidden_handle_stays_behind_the_outer_wall_whatever_of_the_inside_shows():
    """``hidden_guess="near_wall"``: the guess is the opposite of the outer wall on the camera's side, within 5 deg
    of the hidden handle; the whole wall's (the default) is pulled by the part of the inside in view."""
    pts, R = hidden_handle_view_with_part_of_the_inside_lost()
    frame, _, info = _fit_frame(pts, hidden_guess="near_wall")
    assert not bool(info["handle"][0]) and bool(info["far_side"][0])
    assert (frame[0].numpy() @ R)[0, 0] > np.cos(np.radians(5.0))
    assert (_fit_frame(pts)[0][0].numpy() @ R)[0, 0] < np.cos(np.radians(5.0))
    with pytest.raises(ValueError, match="hidden_guess must be"):
        _fit_frame(pts, hidden_guess="behind")


def test_degenerate_and_bad_input():
    g = torch.Generator().manual_seed(0)
    plane = torch.cat([torch.rand(1, 50, 2, generator=g, dtype=torch.float64),
                       torch.zeros(1, 50, 1, dtype=torch.float64)], -1)
    normals = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(1, 50, 3)
    fit = axis_of_revolution(plane, normals)
    assert torch.isfinite(fit.direction).all() and torch.isfinite(fit.point).all()
    frame, origin, _ = revolution_frame(plane, normals)
    assert torch.isfinite(frame).all() and torch.isfinite(origin).all()
    same = torch.zeros(1, 10, 3, dtype=torch.float64)
    assert torch.isfinite(axis_of_revolution(same, normals[:, :10]).direction).all()
    with pytest.raises(ValueError, match="must both be"):
        axis_of_revolution(plane, normals[:, :10])
    with pytest.raises(ValueError, match="at least 6 points"):
        axis_of_revolution(plane[:, :4], normals[:, :4])


def test_the_origin_stays_on_the_vessel_where_the_centroid_moves_with_the_view():
    """The frame's origin (the axis's point halfway between the view's ends along it) in the body frame: on the
    axis and near mid-height, within 3 mm from view to view, from the side and from above; the centroid of
    the points in view moves by more than that."""
    origins, centroids = [], []
    for k, (azimuth, elevation) in enumerate([(0.3, 20.0), (2.0, 45.0), (3.5, 30.0), (5.0, 60.0)]):
        e = np.radians(elevation)
        body = vessel_view(np.array([np.cos(e) * np.cos(azimuth), np.cos(e) * np.sin(azimuth), np.sin(e)]), seed=k)
        pts, R, t = in_camera(body, k + 2)
        _, origin, _ = _fit_frame(pts)
        origins.append(R.T @ (origin[0].numpy() - t))
        centroids.append(body.mean(0))
    origins, centroids = np.array(origins), np.array(centroids)
    assert np.linalg.norm(origins[:, :2], axis=1).max() < 0.002  # on the axis
    spread = max(np.linalg.norm(a - b) for a in origins for b in origins)
    assert spread < 0.003
    assert max(np.linalg.norm(a - b) for a in centroids for b in centroids) > 5 * spread
    assert np.abs(origins[:, 2] - 0.5 * HEIGHT).max() < 0.004  # near the middle of the vessel's height
    with pytest.raises(ValueError, match="extent_quantile"):
        revolution_frame(torch.as_tensor(pts)[None], torch.as_tensor(pts)[None], extent_quantile=0.5)
