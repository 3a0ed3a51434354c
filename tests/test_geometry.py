"""semcorr.geometry against independent references (scipy, closed forms)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from semcorr import geometry as geo


def _scipy_kabsch(src: np.ndarray, tgt: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference weighted Kabsch via scipy's align_vectors (maps src → tgt)."""
    w = w / w.sum()
    cs, ct = (w[:, None] * src).sum(0), (w[:, None] * tgt).sum(0)
    rot, _ = Rotation.align_vectors(tgt - ct, src - cs, weights=w)
    R = rot.as_matrix()
    return R, ct - R @ cs


def _residual(T: np.ndarray, src: np.ndarray, tgt: np.ndarray, w: np.ndarray) -> float:
    d = src @ T[:3, :3].T + T[:3, 3] - tgt
    return float((w * (d**2).sum(1)).sum() / w.sum())


def test_transform_invert_roundtrip():
    g = torch.Generator().manual_seed(0)
    T = geo.random_se3(5, generator=g, dtype=torch.float64)
    P = torch.randn(5, 20, 3, generator=g, dtype=torch.float64)
    back = geo.transform_points(geo.invert_transform(T), geo.transform_points(T, P))
    torch.testing.assert_close(back, P)
    torch.testing.assert_close(T @ geo.invert_transform(T), torch.eye(4, dtype=torch.float64).expand(5, 4, 4))
    assert geo.is_rigid(T).all()


@pytest.mark.parametrize("noise", [0.0, 0.01])
def test_procrustes_matches_scipy_random_and_noisy(noise):
    rng = np.random.default_rng(1)
    B, N = 6, 40
    src = rng.normal(size=(B, N, 3)) * 0.1
    T_true = geo.random_se3(B, generator=torch.Generator().manual_seed(2), dtype=torch.float64).numpy()
    tgt = np.einsum("bij,bnj->bni", T_true[:, :3, :3], src) + T_true[:, None, :3, 3] + rng.normal(size=(B, N, 3)) * noise
    w = rng.uniform(0.1, 1.0, size=(B, N))
    T = geo.weighted_procrustes(torch.from_numpy(src), torch.from_numpy(tgt), torch.from_numpy(w)).numpy()
    for b in range(B):
        R_ref, t_ref = _scipy_kabsch(src[b], tgt[b], w[b])
        np.testing.assert_allclose(T[b, :3, :3], R_ref, atol=1e-6)
        np.testing.assert_allclose(T[b, :3, 3], t_ref, atol=1e-6)
        if noise == 0.0:
            np.testing.assert_allclose(T[b], T_true[b], atol=1e-8)


def test_procrustes_weights_matter():
    """Zero-weighted outliers are ignored; uniform weights are not the same answer."""
    rng = np.random.default_rng(3)
    src = rng.normal(size=(1, 30, 3))
    T_true = geo.random_se3(1, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    tgt = geo.transform_points(T_true, torch.from_numpy(src))
    tgt[0, :5] += 5.0  # outliers
    w = torch.ones(1, 30, dtype=torch.float64)
    w[0, :5] = 0.0
    T_w = geo.weighted_procrustes(torch.from_numpy(src), tgt, w)
    T_u = geo.weighted_procrustes(torch.from_numpy(src), tgt)
    torch.testing.assert_close(T_w, T_true, atol=1e-6, rtol=0)
    assert (T_u - T_true).abs().max() > 0.1


def test_procrustes_fixes_reflections():
    """A mirrored target: the unconstrained optimum is a reflection; ours must stay a proper rotation and
    agree with scipy's (also proper) optimum."""
    rng = np.random.default_rng(5)
    src = rng.normal(size=(4, 25, 3))
    mirror = np.diag([1.0, 1.0, -1.0])
    tgt = src @ mirror.T
    T = geo.weighted_procrustes(torch.from_numpy(src), torch.from_numpy(tgt))
    assert geo.is_rigid(T).all()
    det = torch.linalg.det(T[:, :3, :3])
    torch.testing.assert_close(det, torch.ones(4, dtype=torch.float64))
    for b in range(4):
        R_ref, t_ref = _scipy_kabsch(src[b], tgt[b], np.ones(25))
        T_ref = np.eye(4)
        T_ref[:3, :3], T_ref[:3, 3] = R_ref, t_ref
        # same (minimal) residual as the reference proper optimum
        assert abs(_residual(T[b].numpy(), src[b], tgt[b], np.ones(25)) - _residual(T_ref, src[b], tgt[b], np.ones(25))) < 1e-8


def test_procrustes_planar_cloud_exact():
    """A planar (rank-2) cloud still determines the rotation; the det fix picks the proper one."""
    rng = np.random.default_rng(6)
    src = np.concatenate([rng.normal(size=(3, 30, 2)), np.zeros((3, 30, 1))], axis=-1)
    T_true = geo.random_se3(3, generator=torch.Generator().manual_seed(7), dtype=torch.float64)
    tgt = geo.transform_points(T_true, torch.from_numpy(src))
    T = geo.weighted_procrustes(torch.from_numpy(src), tgt)
    torch.testing.assert_close(T, T_true, atol=1e-7, rtol=0)


def test_procrustes_collinear_cloud_aligns_points():
    """Collinear points fix only two rotational DoF: compare the aligned points, not the matrices."""
    rng = np.random.default_rng(8)
    s = rng.normal(size=(2, 20, 1))
    src = s * np.array([1.0, 2.0, -0.5])
    T_true = geo.random_se3(2, generator=torch.Generator().manual_seed(9), dtype=torch.float64)
    tgt = geo.transform_points(T_true, torch.from_numpy(src))
    T = geo.weighted_procrustes(torch.from_numpy(src), tgt)
    assert geo.is_rigid(T).all()
    torch.testing.assert_close(geo.transform_points(T, torch.from_numpy(src)), tgt, atol=1e-7, rtol=0)


def test_procrustes_gradcheck_float64():
    g = torch.Generator().manual_seed(10)
    src = torch.randn(2, 6, 3, generator=g, dtype=torch.float64, requires_grad=True)
    tgt = (src.detach() @ geo.random_rotation(2, generator=g, dtype=torch.float64).transpose(1, 2)
           + 0.1 * torch.randn(2, 6, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    w = torch.rand(2, 6, generator=g, dtype=torch.float64).add(0.1).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b, c: geo.weighted_procrustes(a, b, c, gradient_eps=0.0), (src, tgt, w))


@pytest.mark.parametrize("case", ["planar", "collinear", "identical", "single_point"])
def test_procrustes_gradients_finite_when_degenerate(case):
    g = torch.Generator().manual_seed(11)
    if case == "planar":
        src = torch.cat([torch.randn(2, 10, 2, generator=g), torch.zeros(2, 10, 1)], dim=-1)
    elif case == "collinear":
        src = torch.randn(2, 10, 1, generator=g) * torch.tensor([1.0, 0.5, 0.2])
    elif case == "identical":
        src = torch.ones(2, 10, 3)
    else:
        src = torch.randn(2, 1, 3, generator=g)
    src = src.double().requires_grad_(True)
    tgt = src.detach().clone().requires_grad_(True)
    T = geo.weighted_procrustes(src, tgt)
    (T[:, :3, :3].sum() + T[:, :3, 3].square().sum()).backward()
    assert torch.isfinite(T).all()
    assert torch.isfinite(src.grad).all() and torch.isfinite(tgt.grad).all()


def test_procrustes_rejects_bad_shapes():
    with pytest.raises(ValueError, match="weighted_procrustes"):
        geo.weighted_procrustes(torch.zeros(1, 5, 3), torch.zeros(1, 4, 3))
    with pytest.raises(ValueError, match="weights"):
        geo.weighted_procrustes(torch.zeros(1, 5, 3), torch.zeros(1, 5, 3), torch.ones(1, 4))


def test_errors_and_random_rotations():
    g = torch.Generator().manual_seed(12)
    R = geo.random_rotation(100, generator=g, dtype=torch.float64)
    assert geo.is_rigid(geo.make_transform(R, torch.zeros(100, 3, dtype=torch.float64))).all()
    angle = torch.tensor([0.3, 1.0, 3.0], dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.randn(3, 3, generator=g, dtype=torch.float64), dim=-1)
    import roma

    R_rel = roma.rotvec_to_rotmat(angle[:, None] * axis)
    err = geo.rotation_error_deg(R[:3] @ R_rel, R[:3])
    torch.testing.assert_close(err, torch.rad2deg(angle))
    T1 = geo.make_transform(R[:3], torch.zeros(3, 3, dtype=torch.float64))
    T2 = geo.make_transform(R[:3], torch.tensor([[0.003, 0.004, 0.0]] * 3, dtype=torch.float64))
    torch.testing.assert_close(geo.translation_error(T1, T2), torch.full((3,), 0.005, dtype=torch.float64))
    yaw = geo.random_yaw(50, axis=(0.0, 0.0, 1.0), generator=g, dtype=torch.float64)
    torch.testing.assert_close(yaw @ torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64), torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64).expand(50, 3))


def test_rotation_to_z_maps_up_onto_z_including_degenerate_directions():
    up = torch.tensor([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0], [0.3, -0.8, -0.5], [0.0, 0.0, 2.0]],
                      dtype=torch.float64)
    R = geo.rotation_to_z(up)
    z = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close((R @ (up / up.norm(dim=1, keepdim=True)).unsqueeze(-1)).squeeze(-1), z.expand(5, 3))
    torch.testing.assert_close(R.transpose(1, 2) @ R, torch.eye(3, dtype=torch.float64).expand(5, 3, 3))
    assert torch.allclose(torch.linalg.det(R), torch.ones(5, dtype=torch.float64))
    torch.testing.assert_close(R[1], torch.eye(3, dtype=torch.float64))  # already upright: no turn


def test_yaw_transforms_are_the_cyclic_group_about_z():
    Y = geo.yaw_transforms(4, torch.float64)
    assert Y.shape == (4, 4, 4) and bool(geo.is_rigid(Y).all())
    torch.testing.assert_close(Y[0], torch.eye(4, dtype=torch.float64))
    torch.testing.assert_close(Y[1] @ torch.tensor([1.0, 0, 0, 1], dtype=torch.float64),
                               torch.tensor([0.0, 1, 0, 1], dtype=torch.float64), atol=1e-12, rtol=0)  # +90° about z
    torch.testing.assert_close(Y[1] @ Y[3], torch.eye(4, dtype=torch.float64), atol=1e-12, rtol=0)
    assert torch.allclose(Y[:, 2, :], torch.tensor([0.0, 0, 1, 0], dtype=torch.float64))  # z untouched
    with pytest.raises(ValueError, match="k must be >= 1"):
        geo.yaw_transforms(0)


def test_yaw_to_x_turns_the_horizontal_direction_onto_x():
    d = torch.tensor([[0.0, 2.0, 0.5], [-1.0, -1.0, 3.0], [1e-9, 0.0, 1.0], [0.3, 0.0, 0.0]], dtype=torch.float64)
    R = geo.yaw_to_x(d)
    turned = (R @ d.unsqueeze(-1)).squeeze(-1)
    torch.testing.assert_close(turned[:2, 1], torch.zeros(2, dtype=torch.float64), atol=1e-12, rtol=0)
    assert bool((turned[:2, 0] > 0).all())
    torch.testing.assert_close(turned[:, 2], d[:, 2])  # a turn about z: heights stay
    torch.testing.assert_close(R.transpose(1, 2) @ R, torch.eye(3, dtype=torch.float64).expand(4, 3, 3))
    assert torch.allclose(torch.linalg.det(R), torch.ones(4, dtype=torch.float64))
    torch.testing.assert_close(R[2], torch.eye(3, dtype=torch.float64))  # no horizontal part: no turn
    torch.testing.assert_close(R[3], torch.eye(3, dtype=torch.float64))  # already along +x
    # turning a direction with a horizontal part first does not change where it ends up
    Y, keep = geo.yaw_transforms(8, torch.float64)[3, :3, :3], [0, 1, 3]
    torch.testing.assert_close(geo.yaw_to_x(d[keep] @ Y.T) @ Y, R[keep], atol=1e-12, rtol=0)


def test_consensus_transform_averages_where_the_estimates_put_the_points():
    g = torch.Generator().manual_seed(3)
    P = torch.randn(2, 30, 3, generator=g, dtype=torch.float64)
    T = geo.random_se3(2, generator=g, dtype=torch.float64)
    # one estimate, or K equal ones: that estimate
    torch.testing.assert_close(geo.consensus_transform(P, T.unsqueeze(0)), T, atol=1e-9, rtol=0)
    torch.testing.assert_close(geo.consensus_transform(P, T.expand(5, 2, 4, 4)), T, atol=1e-9, rtol=0)
    # pure translations: their mean; estimates spread symmetrically about T: T
    shifts = geo.translation_transform(torch.tensor([[[0.1, 0, 0]] * 2, [[0, 0.3, 0]] * 2], dtype=torch.float64))
    mean = geo.consensus_transform(P, shifts)
    torch.testing.assert_close(mean[:, :3, 3], torch.tensor([[0.05, 0.15, 0.0]] * 2, dtype=torch.float64))
    torch.testing.assert_close(mean[:, :3, :3], torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    # estimates 45° either side of T (about z, after T): the consensus is much nearer T than either
    Y = geo.yaw_transforms(8, torch.float64)[1]
    spread = torch.stack([Y @ T, Y.T @ T])
    C = geo.consensus_transform(P, spread)
    assert float(geo.rotation_error_deg(spread[0], T).min()) == pytest.approx(45.0)
    assert float(geo.rotation_error_deg(C, T).max()) < 4.5
    # its cost is no worse than either estimate's
    def cost(X):
        return sum(((geo.transform_points(X, P) - geo.transform_points(E, P)) ** 2).sum() for E in spread)
    assert cost(C) <= min(cost(E) for E in spread) + 1e-9


def _sphere(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    p = torch.randn(1, n, 3, generator=g, dtype=torch.float64)
    return p / p.norm(dim=-1, keepdim=True) * 0.04


def test_local_normals_of_a_sphere_and_a_cylinder_point_outwards():
    p = _sphere(400, 0)
    n = geo.local_normals(p, 16)
    radial = p / p.norm(dim=-1, keepdim=True)
    assert (n * radial).sum(-1).min() > 0.95
    torch.testing.assert_close(n.norm(dim=-1), torch.ones(1, 400, dtype=torch.float64))
    g = torch.Generator().manual_seed(1)
    a, z = torch.rand(1, 500, generator=g) * 2 * torch.pi, torch.rand(1, 500, generator=g) * 0.1
    cyl = torch.stack([0.04 * a.cos(), 0.04 * a.sin(), z], dim=-1).double()
    n = geo.local_normals(cyl, 12)
    assert n[..., 2].abs().max() < 0.2  # perpendicular to the axis
    assert (n[..., :2] * cyl[..., :2] / 0.04).sum(-1).min() > 0.9  # and outwards


def test_local_normals_turn_with_the_cloud_and_ignore_translation():
    g = torch.Generator().manual_seed(3)
    p = _sphere(300, 2) * torch.tensor([1.0, 0.6, 0.3], dtype=torch.float64)  # an ellipsoid: no symmetry to hide errors
    R = torch.as_tensor(Rotation.random(random_state=4).as_matrix())
    t = torch.randn(1, 1, 3, generator=g, dtype=torch.float64)
    n = geo.local_normals(p, 10)
    torch.testing.assert_close(geo.local_normals(p @ R.T + t, 10), n @ R.T, atol=1e-6, rtol=0)
    # k larger than the cloud uses every point; a sign flip of the cloud flips the normals
    assert geo.local_normals(p[:, :5], 50).shape == (1, 5, 3)
    torch.testing.assert_close(geo.local_normals(-p, 10), -n, atol=1e-6, rtol=0)


def test_local_normals_degenerate_and_bad_inputs():
    n = geo.local_normals(torch.zeros(2, 6, 3), 4)
    assert torch.isfinite(n).all() and torch.allclose(n.norm(dim=-1), torch.ones(2, 6))
    p = _sphere(20, 5).float().requires_grad_(True)
    assert not geo.local_normals(p, 5).requires_grad
    with pytest.raises(ValueError, match="k must be >= 3"):
        geo.local_normals(p, 2)
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        geo.local_normals(torch.zeros(6, 3), 4)


def test_local_normals_pool_keeps_the_neighbourhood_size_of_a_sparse_sample():
    """With ``pool`` the normals of a dense cloud are those of its evenly spaced ``pool`` points: at the pool's
    own rows they equal the normals computed on the pool alone."""
    p = _sphere(3000, 6) * torch.tensor([1.0, 0.7, 0.5], dtype=torch.float64)
    rows = torch.linspace(0, 2999, 256).round().long()
    torch.testing.assert_close(geo.local_normals(p, 16, pool=256)[:, rows], geo.local_normals(p[:, rows], 16))
    torch.testing.assert_close(geo.local_normals(p[:, :200], 16, pool=256), geo.local_normals(p[:, :200], 16))
    with pytest.raises(ValueError, match="pool must hold"):
        geo.local_normals(p, 16, pool=8)


def test_procrustes_in_inference_mode_first_does_not_break_later_training():
    """A first call under torch.inference_mode (validation, prediction) must leave later backward passes of the
    same process working (roma caches a constant on first use). A fresh process: the cache is process-wide."""
    import subprocess
    import sys

    code = (
        "import torch\n"
        "from semcorr.geometry import weighted_procrustes\n"
        "g = torch.Generator().manual_seed(0)\n"
        "src = torch.randn(2, 16, 3, generator=g)\n"
        "with torch.inference_mode():\n"
        "    weighted_procrustes(src, src + 0.1)\n"
        "tgt = torch.randn(2, 16, 3, generator=g, requires_grad=True)\n"
        "weighted_procrustes(src, tgt)[..., :3, 3].sum().backward()\n"
        "assert torch.isfinite(tgt.grad).all()\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]


# ---------------------------------------------------------------------------- closed forms without roma
def test_rotvec_geodesic_and_nearest_rotation_match_roma():
    """The closed forms prediction uses instead of roma (whose import costs seconds) give roma's answers:
    Rodrigues (and its first-order form near 0), the chord-based geodesic angle, and the nearest proper
    rotation (also for reflections and rank-deficient matrices)."""
    import roma

    g = torch.Generator().manual_seed(0)
    v = torch.randn(500, 3, generator=g, dtype=torch.float64) * 2.0
    v[:5] *= 1e-9  # below eps: the first-order branch
    torch.testing.assert_close(geo.rotvec_to_rotmat(v), roma.rotvec_to_rotmat(v), atol=1e-12, rtol=0)
    R1, R2 = roma.random_rotmat(500, dtype=torch.float64, generator=g), roma.random_rotmat(500, dtype=torch.float64, generator=g)
    torch.testing.assert_close(geo.geodesic_distance(R1, R2), roma.rotmat_geodesic_distance(R1, R2), atol=1e-10, rtol=0)
    M = torch.randn(500, 3, 3, generator=g, dtype=torch.float64)
    M[:50, :, 2] = 0.0  # rank 2
    M[50:100] = -M[50:100].transpose(1, 2)  # many with det < 0
    R = geo.nearest_rotation(M)
    torch.testing.assert_close(R, roma.special_procrustes(M), atol=1e-9, rtol=0)
    assert bool(geo.is_rigid(geo.make_transform(R, torch.zeros(500, 3, dtype=torch.float64))).all())


def test_weighted_procrustes_without_gradients_equals_the_differentiable_solve():
    """Prediction (no gradient) solves Procrustes in closed form, training through roma: same transform."""
    g = torch.Generator().manual_seed(3)
    src = torch.randn(4, 30, 3, generator=g)
    T = geo.random_se3(4, generator=g)
    tgt = geo.transform_points(T, src) + 0.01 * torch.randn(4, 30, 3, generator=g)
    w = torch.rand(4, 30, generator=g)
    with torch.no_grad():
        fast = geo.weighted_procrustes(src, tgt, w)
    src_grad = src.clone().requires_grad_(True)
    slow = geo.weighted_procrustes(src_grad, tgt, w)
    assert slow.requires_grad
    torch.testing.assert_close(fast, slow.detach(), atol=1e-5, rtol=0)
    torch.testing.assert_close(fast, T, atol=0.02, rtol=0)
