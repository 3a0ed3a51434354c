"""Training pairs, augmentation, losses, the Lightning module (checkpoints) and an overfit run."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from semcorr.contracts.model import CrossPoseOutput
from semcorr.geometry import invert_transform, random_se3, transform_points
from semcorr.model.data import CrossPoseDataModule, TrainingPair, load_pair, save_pair
from semcorr.model.losses import cross_pose_losses
from semcorr.model.synthetic import make_synthetic_pair


def _trainer(tmp_path, **kwargs):
    import lightning as L

    defaults = dict(logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                    accelerator="cpu", default_root_dir=str(tmp_path))
    return L.Trainer(**{**defaults, **kwargs})


# ---------------------------------------------------------------------------- pairs on disk
def test_save_load_roundtrip(tmp_path):
    pair = make_synthetic_pair(seed=1, feature_dim=5, n_points=64)
    path = save_pair(tmp_path / "p.npz", pair)
    back = load_pair(path)
    for name in ("points_a", "feats_a", "points_b", "feats_b"):
        np.testing.assert_array_equal(getattr(back, name), getattr(pair, name))
        assert getattr(back, name).dtype == np.float32
    np.testing.assert_array_equal(back.T_goal_from_start, pair.T_goal_from_start)
    assert back.T_goal_from_start.dtype == np.float64
    assert back.meta == pair.meta and back.feature_dim == 5
    assert back.later_a is None
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write leaves no temporary file
    later = np.random.default_rng(0).normal(size=(20, 3))
    back = load_pair(save_pair(tmp_path / "later.npz", replace(pair, later_a=later)))
    np.testing.assert_array_equal(back.later_a, later.astype(np.float32))
    assert back.later_a.dtype == np.float32


def _write_npz(path, **arrays):
    np.savez(path, **arrays)
    return path


def test_load_pair_errors_name_file_and_field(tmp_path):
    good = make_synthetic_pair(seed=2, feature_dim=3, n_points=32)
    fields = {n: getattr(good, n) for n in ("points_a", "feats_a", "points_b", "feats_b", "T_goal_from_start")}
    meta = np.array("{}")
    missing = _write_npz(tmp_path / "missing.npz", **{k: v for k, v in fields.items() if k != "feats_b"}, meta=meta)
    with pytest.raises(ValueError, match=r"missing\.npz.*feats_b"):
        load_pair(missing)
    bad_shape = _write_npz(tmp_path / "shape.npz", **{**fields, "feats_a": fields["feats_a"][:-1]}, meta=meta)
    with pytest.raises(ValueError, match=r"shape\.npz.*feats_a"):
        load_pair(bad_shape)
    T = fields["T_goal_from_start"].copy()
    T[:3, :3] *= 1.1
    nonrigid = _write_npz(tmp_path / "scaled.npz", **{**fields, "T_goal_from_start": T}, meta=meta)
    with pytest.raises(ValueError, match=r"scaled\.npz.*T_goal_from_start.*rigid"):
        load_pair(nonrigid)
    mismatch = _write_npz(tmp_path / "width.npz", **{**fields, "feats_b": np.zeros((32, 4), np.float32)}, meta=meta)
    with pytest.raises(ValueError, match=r"width\.npz.*feats_b"):
        load_pair(mismatch)
    with pytest.raises(ValueError, match="does not exist"):
        load_pair(tmp_path / "nope.npz")
    flat = _write_npz(tmp_path / "later.npz", **fields, later_a=np.zeros((5, 2)), meta=meta)
    with pytest.raises(ValueError, match=r"later\.npz.*later_a.*\(K, 3\)"):
        load_pair(flat)


# ---------------------------------------------------------------------------- data module
def test_datamodule_feature_dim_and_add_pairs(tmp_path):
    dm = CrossPoseDataModule(synthetic_pairs=1, synthetic_feature_dim=7, num_points=32, batch_size=2, steps=3)
    assert dm.feature_dim == 7
    save_pair(tmp_path / "p.npz", make_synthetic_pair(seed=3, feature_dim=7, n_points=40))
    dm2 = CrossPoseDataModule(pairs=[str(tmp_path / "p.npz")], num_points=16, batch_size=2, steps=3)
    dm2.add_pairs([make_synthetic_pair(seed=4, feature_dim=7, n_points=20)])
    assert dm2.feature_dim == 7 and len(dm2.all_pairs()) == 2
    dm2.add_pairs([make_synthetic_pair(seed=5, feature_dim=3, n_points=20)])
    with pytest.raises(ValueError, match="different feature widths"):
        _ = dm2.feature_dim
    with pytest.raises(ValueError, match="no training pairs"):
        _ = CrossPoseDataModule().feature_dim


@pytest.mark.parametrize("rotation,scene_rotation", [("arbitrary", "none"), ("upright", "none"),
                                                     ("upright", "upright"), ("arbitrary", "arbitrary")])
def test_augmentation_keeps_the_interaction(rotation, scene_rotation):
    """Every sample is a rigid re-posing of the pair: the ground truth still puts A where it was relative
    to B; points are resampled (with replacement when the object is smaller than num_points)."""
    pair = make_synthetic_pair(seed=6, feature_dim=4, n_points=40)
    dm = CrossPoseDataModule(num_points=64, batch_size=4, steps=5, val_transforms=3, rotation=rotation, seed=1,
                             scene_rotation=scene_rotation)
    dm.add_pairs([pair])
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    assert batch["points_a"].shape == (4, 64, 3) and batch["feats_a"].shape == (4, 64, 4)
    goal_orig = pair.points_a.astype(np.float64) @ pair.T_goal_from_start[:3, :3].T + pair.T_goal_from_start[:3, 3]
    starts = []
    for i in range(4):
        ia, ib = batch["index_a"][i].numpy(), batch["index_b"][i].numpy()
        T = batch["T_goal_from_start"][i].double()
        goal = transform_points(T[None], batch["points_a"][i].double()[None])[0].numpy()
        d_new = np.linalg.norm(goal[:, None] - batch["points_b"][i].double().numpy()[None], axis=-1)
        d_old = np.linalg.norm(goal_orig[ia][:, None] - pair.points_b[ib].astype(np.float64)[None], axis=-1)
        np.testing.assert_allclose(d_new, d_old, atol=1e-5)
        np.testing.assert_array_equal(batch["feats_a"][i].numpy(), pair.feats_a[ia])
        starts.append(batch["points_a"][i].mean(0))
    assert torch.stack(starts).std(0).max() > 0.01  # poses differ between samples
    up = batch["up"].double().numpy()
    if scene_rotation != "arbitrary":  # yaws keep the up direction (camera -y by default)
        np.testing.assert_allclose(up, np.tile([0, -1.0, 0], (4, 1)), atol=1e-6)
    else:
        assert np.abs(up - [0, -1.0, 0]).max() > 1e-2
    np.testing.assert_allclose(np.linalg.norm(up, axis=1), 1.0, atol=1e-5)
    if rotation == "upright" and scene_rotation == "none":  # A only turns about the up axis (camera -y)
        # T_new = T_gt G^-1 with G the augmentation: G^-1 = T_gt^-1 T_new must fix the up axis
        G_inv = np.linalg.inv(pair.T_goal_from_start[:3, :3]) @ batch["T_goal_from_start"][0, :3, :3].double().numpy()
        np.testing.assert_allclose(G_inv @ np.array([0, -1.0, 0]), [0, -1.0, 0], atol=1e-5)
        assert np.abs(G_inv - np.eye(3)).max() > 1e-3
    # validation transforms are fixed: two loaders give the same batch
    v1, v2 = next(iter(dm.val_dataloader())), next(iter(dm.val_dataloader()))
    torch.testing.assert_close(v1["T_goal_from_start"], v2["T_goal_from_start"])
    assert not torch.allclose(v1["T_goal_from_start"], batch["T_goal_from_start"][: len(v1["T_goal_from_start"])])


def test_scale_augmentation_scales_the_whole_interaction():
    """scale_augment=0.5: each sample is the pair re-posed and scaled by one factor in [1/1.5, 1.5] about B's
    centroid; the goal stays a rigid motion that puts A where it was relative to B, at that scale. Off (0),
    the samples are exactly those of a dataset without the option."""
    from semcorr.model.data import CrossPoseDataset

    pair = make_synthetic_pair(seed=6, feature_dim=4, n_points=40)
    up = np.array([0, -1.0, 0])
    goal_orig = pair.points_a.astype(np.float64) @ pair.T_goal_from_start[:3, :3].T + pair.T_goal_from_start[:3, 3]
    ds = CrossPoseDataset([pair], 16, 64, "upright", seed=2, up_axis=up, scale_augment=0.5)
    scales = []
    for i in range(16):
        x = ds[i]
        ia, ib = x["index_a"].numpy(), x["index_b"].numpy()
        T = x["T_goal_from_start"].double()
        R = T[:3, :3].numpy()
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
        assert np.linalg.det(R) > 0
        goal = transform_points(T[None], x["points_a"].double()[None])[0].numpy()
        d_new = np.linalg.norm(goal[:, None] - x["points_b"].double().numpy()[None], axis=-1)
        d_old = np.linalg.norm(goal_orig[ia][:, None] - pair.points_b[ib].astype(np.float64)[None], axis=-1)
        s = float(np.median(d_new / d_old))
        np.testing.assert_allclose(d_new, s * d_old, rtol=1e-4, atol=1e-6)
        scales.append(s)
    assert 1 / 1.5 - 1e-6 <= min(scales) and max(scales) <= 1.5 + 1e-6
    assert min(scales) < 0.9 and max(scales) > 1.1  # the factor varies between samples
    plain = CrossPoseDataset([pair], 4, 64, "upright", seed=2, up_axis=up)
    off = CrossPoseDataset([pair], 4, 64, "upright", seed=2, up_axis=up, scale_augment=0.0)
    for i in range(4):
        torch.testing.assert_close(plain[i]["points_a"], off[i]["points_a"])
        torch.testing.assert_close(plain[i]["T_goal_from_start"], off[i]["T_goal_from_start"])
    with pytest.raises(ValueError, match="scale_augment must be in"):
        CrossPoseDataset([pair], 1, 8, "upright", 0, up, scale_augment=-0.1)


def _hemisphere(n: int, rng) -> np.ndarray:
    """(n, 3) points on the camera-facing half (z < 0.5) of a unit-radius sphere centred at z = 1 m."""
    v = rng.normal(size=(4 * n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = v[v[:, 2] < 0][:n]
    return (v * 0.05 + [0, 0, 1.0]).astype(np.float32)


def test_view_augmentation_keeps_points_a_second_camera_sees():
    """view_augment=1: every sample draws only from the points whose (estimated, camera-oriented) normals
    face some view direction with the configured elevation above the table; the interaction is kept."""
    from semcorr.model.data import CrossPoseDataset, visible_rows

    rng = np.random.default_rng(0)
    pa, pb = _hemisphere(400, rng), _hemisphere(400, rng) + np.float32([0.2, 0, 0])
    pair = TrainingPair(pa, np.zeros((400, 0), np.float32), pb, np.zeros((400, 0), np.float32), np.eye(4),
                        up=np.array([0, -1.0, 0]))
    ds = CrossPoseDataset([pair], 12, 3000, "upright", seed=3, up_axis=np.array([0, -1.0, 0]), view_augment=1.0,
                          view_elevation_deg=(30.0, 60.0), view_min_keep=0.2)
    outward = (pa - [0, 0, 1.0]) / 0.05  # true normals of the hemisphere (face the camera at the origin)
    kept = []
    for i in range(12):
        s = ds[i]
        rows = np.unique(s["index_a"].numpy())
        kept.append(len(rows) / 400)
        # one direction explains the kept rows: their mean true normal is a view 30–60° above the table
        d = outward[rows].mean(0)
        d /= np.linalg.norm(d)
        elevation = np.degrees(np.arcsin(np.clip(d @ [0, -1.0, 0], -1, 1)))
        assert 15 < elevation < 75, elevation
        assert (outward[rows] @ d > -0.3).mean() > 0.9
    assert 0.2 <= min(kept) and max(kept) < 0.8  # culling happened, never below view_min_keep
    assert len({round(k, 3) for k in kept}) > 3  # directions differ between samples
    # plain sampling keeps the whole cloud available
    plain = CrossPoseDataset([pair], 1, 2000, "upright", seed=3, up_axis=np.array([0, -1.0, 0]))
    assert len(np.unique(plain[0]["index_a"].numpy())) > 380
    # visible_rows: the most facing rows when too few face the view
    normals = np.array([[0, 0, -1.0], [0, 0, -1.0], [0, 0, 1.0], [0.6, 0, 0.8]])
    np.testing.assert_array_equal(visible_rows(normals, np.array([0, 0, 1.0]), 0.25), [2, 3])
    np.testing.assert_array_equal(visible_rows(normals, np.array([1.0, 0, 0]), 0.75), [0, 1, 3])
    with pytest.raises(ValueError, match="view_augment"):
        CrossPoseDataset([pair], 1, 8, "upright", 0, np.array([0, -1.0, 0]), view_augment=1.5)
    with pytest.raises(ValueError, match="view_elevation_deg"):
        CrossPoseDataset([pair], 1, 8, "upright", 0, np.array([0, -1.0, 0]), view_elevation_deg=(60.0, 30.0))


# ---------------------------------------------------------------------------- losses
def test_losses_zero_for_perfect_prediction_and_weighted():
    g = torch.Generator().manual_seed(0)
    pa, pb = torch.randn(2, 10, 3, generator=g), torch.randn(2, 12, 3, generator=g)
    T_gt = random_se3(2, generator=g)
    perfect = CrossPoseOutput(T_gt, transform_points(T_gt, pa), transform_points(invert_transform(T_gt), pb))
    losses = cross_pose_losses(perfect, pa, pb, T_gt)
    for k in ("disp", "corr", "cons"):
        assert losses[k] < 1e-3
    off = CrossPoseOutput(T_gt, perfect.virtual_a + torch.tensor([0.0, 0.0, 0.5]), perfect.virtual_b)
    lo = cross_pose_losses(off, pa, pb, T_gt, lambda_disp=1, lambda_corr=1, lambda_cons=1)
    torch.testing.assert_close(lo["corr"], torch.tensor(0.5), atol=1e-3, rtol=0)
    torch.testing.assert_close(lo["cons"], torch.tensor(0.5), atol=1e-3, rtol=0)
    lo2 = cross_pose_losses(off, pa, pb, T_gt, lambda_disp=1, lambda_corr=2, lambda_cons=0)
    torch.testing.assert_close(lo2["loss"], lo["disp"] + 2 * lo["corr"])


# ---------------------------------------------------------------------------- module & checkpoints
@pytest.mark.parametrize("model_name", ["semcorr", "taxpose"])
def test_checkpoint_roundtrip_same_prediction(tmp_path, model_name):
    from semcorr.model.module import CrossPoseModule
    from semcorr.registry import create_model

    torch.manual_seed(0)
    small = create_model(model_name, feature_dim=8).contract_test_kwargs()
    small.pop("feature_dim")
    dm = CrossPoseDataModule(synthetic_pairs=1, synthetic_feature_dim=6, num_points=32, batch_size=2, steps=3, val_transforms=2)
    module = CrossPoseModule(model=model_name, model_kwargs=small, feature_dim=dm.feature_dim, lr=1e-3)
    trainer = _trainer(tmp_path, max_steps=3, limit_val_batches=1, num_sanity_val_steps=0)
    trainer.fit(module, dm)
    ckpt = tmp_path / "m.ckpt"
    trainer.save_checkpoint(ckpt)
    loaded = CrossPoseModule.load_from_checkpoint(ckpt, map_location="cpu")
    assert loaded.hparams.model == model_name and loaded.model.config() == module.model.config()
    pair = dm.all_pairs()[0]
    args = (pair.points_a, pair.feats_a, pair.points_b, pair.feats_b)
    T1, T2 = module.predict_transform(*args), loaded.predict_transform(*args)
    assert isinstance(T1, np.ndarray) and T1.shape == (4, 4) and T1.dtype == np.float64
    np.testing.assert_allclose(T1, T2, atol=1e-6)
    stacked = [torch.from_numpy(np.stack([x, x])) for x in args]
    batched = loaded.predict_transform(*stacked)
    assert torch.is_tensor(batched) and batched.shape == (2, 4, 4) and batched.dtype == torch.float64
    torch.testing.assert_close(batched, module.predict_transform(*stacked))
    # batched ≈ single (DGCNN's k-NN may flip near-ties between batch layouts: loose tolerance)
    np.testing.assert_allclose(batched[0].numpy(), T2, atol=1e-2)
    # a different model after more training would differ: the comparison above is not vacuous
    with torch.no_grad():
        for p in loaded.model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    assert np.abs(loaded.predict_transform(*args) - T1).max() > 1e-5


def test_predict_transform_is_frame_consistent():
    """Moving the whole input scene by G moves the prediction to G T G^-1 for translations (exact for our
    translation-equivariant model, including the module's centring and scaling)."""
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(0)
    module = CrossPoseModule(model="semcorr", model_kwargs={"emb_dim": 32, "ff_dim": 64}, feature_dim=4)
    for head in (module.model.residual_a, module.model.residual_b):
        torch.nn.init.normal_(head[-1].weight, std=0.1)
    pair = make_synthetic_pair(seed=7, feature_dim=4, n_points=40)
    T = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b)
    shift = np.array([0.3, -0.2, 0.5], np.float32)
    T2 = module.predict_transform(pair.points_a + shift, pair.feats_a, pair.points_b + shift, pair.feats_b)
    G = np.eye(4)
    G[:3, 3] = shift
    np.testing.assert_allclose(T2, G @ T @ np.linalg.inv(G), atol=2e-4)  # float32 round-off


def _untrained_yaw_module(**kwargs):
    """A small untrained CrossPoseModule (seed 0, z up) whose residual heads are not zero, so its prediction is
    not a plain Procrustes fit of the attention's points."""
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(0)
    module = CrossPoseModule(model="semcorr", model_kwargs={"emb_dim": 32, "ff_dim": 64}, feature_dim=4,
                             up_axis=[0.0, 0.0, 1.0], **kwargs)
    for head in (module.model.residual_a, module.model.residual_b):
        torch.nn.init.normal_(head[-1].weight, std=0.1)
    return module


def _turned_scene(pair, k: int, i: int):
    """(4, 4) turn by 360°·i/k about z through B's centroid, and ``predict(module, yaws)`` of ``pair`` so turned."""
    from semcorr.geometry import yaw_transforms

    pa, pb = pair.points_a.astype(np.float64), pair.points_b.astype(np.float64)
    G = np.eye(4)
    G[:3, 3] = pb.mean(0)
    G = G @ yaw_transforms(k, torch.float64)[i].numpy() @ np.linalg.inv(G)

    def predict(module, yaws=1):
        return module.predict_transform((pa @ G[:3, :3].T + G[:3, 3]).astype(np.float32), pair.feats_a,
                                        (pb @ G[:3, :3].T + G[:3, 3]).astype(np.float32), pair.feats_b, yaws=yaws)

    return G, predict


def test_yaw_augmentation_makes_the_prediction_equivariant_to_its_yaws():
    """With ``yaws=K`` the K turned predictions of a scene turned by 360°/K about the up axis through B's
    centroid are those of the unturned scene, permuted: the merged prediction turns with the scene exactly.
    A single prediction of an untrained model does not (the check is not vacuous); ``yaws=1`` is the plain
    prediction; bad values are a clear error."""
    module = _untrained_yaw_module()
    pair = make_synthetic_pair(seed=7, feature_dim=4, n_points=40)
    G, predict_turned = _turned_scene(pair, 4, 1)  # +90° about z through B's centroid

    plain = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b)
    np.testing.assert_allclose(module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b,
                                                        yaws=1), plain)
    assert np.abs(predict_turned(module, 1) - G @ plain @ np.linalg.inv(G)).max() > 1e-3
    merged = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b, yaws=4)
    np.testing.assert_allclose(predict_turned(module, 4), G @ merged @ np.linalg.inv(G), atol=5e-4)
    assert np.abs(merged - plain).max() > 1e-4  # the augmentation changes the estimate
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="yaws must be an integer >= 1"):
            module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b, yaws=bad)


def test_layout_yaw_frame_makes_the_prediction_invariant_to_the_scene_yaw():
    """``yaw_frame="layout"``: an untrained model's single prediction turns exactly with the scene for any yaw
    about the up axis (B's centroid fixed), so test-time yaws are skipped; the default frame does not; the
    setting is saved with the module; a bad value is a clear error."""
    from semcorr.model.module import CrossPoseModule

    pair = make_synthetic_pair(seed=7, feature_dim=4, n_points=40)
    G, predict_turned = _turned_scene(pair, 8, 3)  # +135° about z through B's centroid
    moved = {}
    for frame in ("none", "layout"):
        module = _untrained_yaw_module(yaw_frame=frame)
        plain = module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b)
        moved[frame] = np.abs(predict_turned(module) - G @ plain @ np.linalg.inv(G)).max()
        if frame == "layout":
            assert module.hparams.yaw_frame == "layout"
            np.testing.assert_allclose(module.predict_transform(pair.points_a, pair.feats_a, pair.points_b,
                                                                pair.feats_b, yaws=4), plain)
    assert moved["layout"] < 1e-4 < 1e-3 < moved["none"], moved
    with pytest.raises(ValueError, match="yaw_frame must be one of"):
        CrossPoseModule(yaw_frame="camera")


# ---------------------------------------------------------------------------- overfit
def overfit_run(tmp_path, steps: int = 150, seed: int = 4, lr: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Train a small SemCorrModel on ONE synthetic pair (two distinct random shapes, A carved to fit B,
    smooth random features) under fresh arbitrary rotations; return the rotation (deg) and translation (mm)
    errors on 32 held-out random transforms of that pair."""
    import lightning as L

    from semcorr.model.module import CrossPoseModule

    L.seed_everything(0, verbose=False)
    dm = CrossPoseDataModule(num_points=128, batch_size=8, steps=steps, val_transforms=32, rotation="arbitrary", seed=0,
                             scene_rotation="none")
    dm.add_pairs([make_synthetic_pair(seed=seed, feature_dim=16, n_points=512)])
    module = CrossPoseModule(model="semcorr", model_kwargs={"emb_dim": 64, "ff_dim": 128}, feature_dim=dm.feature_dim, lr=lr)
    _trainer(tmp_path, max_steps=steps, limit_val_batches=0, num_sanity_val_steps=0).fit(module, dm)
    rot, trans = [], []
    for batch in dm.val_dataloader():
        T = module.predict_transform(batch["points_a"], batch["feats_a"], batch["points_b"], batch["feats_b"],
                                     up=batch["up"])
        r, t = module.pose_errors(T, batch["T_goal_from_start"].double(), batch["points_a"].double())
        rot.append(r.numpy())
        trans.append(t.numpy())
    return np.concatenate(rot), np.concatenate(trans)


@pytest.mark.slow
def test_overfit_one_pair_recovers_held_out_transforms(tmp_path):
    rot, trans = overfit_run(tmp_path)
    assert np.median(trans) < 2.0, f"median translation error {np.median(trans):.2f} mm"
    assert np.median(rot) < 2.0, f"median rotation error {np.median(rot):.2f} deg"


def test_bf16_mixed_precision_step(tmp_path):
    """Lightning's bf16 autocast works end to end (the SVD runs in float32 inside)."""
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(0)
    dm = CrossPoseDataModule(synthetic_pairs=1, synthetic_feature_dim=4, num_points=32, batch_size=2, steps=2, val_transforms=2)
    module = CrossPoseModule(model_kwargs={"emb_dim": 32, "ff_dim": 64}, feature_dim=dm.feature_dim)
    trainer = _trainer(tmp_path, max_steps=2, precision="bf16-mixed", limit_val_batches=1, num_sanity_val_steps=0)
    trainer.fit(module, dm)
    metrics = trainer.callback_metrics
    assert torch.isfinite(metrics["train/loss"]) and torch.isfinite(metrics["val/rot_err_deg_median"])


# ---------------------------------------------------------------------------- resuming and the run's checkpoint
def test_datamodule_settings_are_checked_when_it_is_made():
    from semcorr.errors import InputError

    with pytest.raises(InputError, match=r"view_augment must be in \[0, 1\].*got 2"):
        CrossPoseDataModule(synthetic_pairs=1, view_augment=2.0)
    with pytest.raises(InputError, match=r"steps must be > 0, got 0 \(data\.steps; --data\.steps N\)"):
        CrossPoseDataModule(synthetic_pairs=1, steps=0)


def test_resumable_loader_serves_the_rest_of_an_interrupted_pass():
    from semcorr.model.data import CrossPoseDataset, ResumableDataLoader

    pair = make_synthetic_pair(seed=0, feature_dim=3, n_points=40)
    ds = CrossPoseDataset([pair], length=14, num_points=8, rotation="arbitrary", seed=1, up_axis=np.array([0, 0, 1.0]))
    full = list(ResumableDataLoader(ds, batch_size=4))
    interrupted = ResumableDataLoader(ds, batch_size=4)
    for k, _ in enumerate(interrupted, start=1):
        if k == 2:
            break
    state = interrupted.state_dict()
    assert state == {"batches_served": 2}
    resumed = ResumableDataLoader(ds, batch_size=4)
    resumed.load_state_dict(state)
    assert len(resumed) == len(full) == 4  # the epoch keeps its length
    rest = list(resumed)
    assert len(rest) == 2 and resumed.state_dict() == {"batches_served": 4}
    for got, want in zip(rest, full[2:]):
        for key in want:
            torch.testing.assert_close(got[key], want[key])
    assert len(list(resumed)) == 4  # the next pass starts from the beginning


def test_run_checkpoint_keeps_last_ckpt_every_n_steps_and_at_the_end(tmp_path):
    import lightning as L

    from semcorr.errors import InputError
    from semcorr.model.callbacks import RunCheckpoint
    from semcorr.model.module import CrossPoseModule

    last = tmp_path / "checkpoints" / "last.ckpt"
    seen: list[tuple[int, int | None]] = []

    class Probe(L.Callback):  # what last.ckpt holds when each batch starts
        def on_train_batch_start(self, trainer, *args):
            step = torch.load(last, weights_only=True)["global_step"] if last.exists() else None
            seen.append((trainer.global_step, step))

    with pytest.raises(InputError, match="every_n_steps must be a whole number of steps > 0"):
        RunCheckpoint(every_n_steps=0)
    torch.manual_seed(0)
    dm = CrossPoseDataModule(synthetic_pairs=1, synthetic_feature_dim=4, num_points=16, batch_size=2, steps=7,
                             val_transforms=1)
    module = CrossPoseModule(model_kwargs={"emb_dim": 16, "ff_dim": 16}, feature_dim=dm.feature_dim)
    trainer = _trainer(tmp_path, max_steps=7, enable_checkpointing=True, num_sanity_val_steps=0,
                       callbacks=[RunCheckpoint(every_n_steps=3), Probe()])
    trainer.fit(module, dm)
    assert seen == [(0, None), (1, None), (2, None), (3, 3), (4, 3), (5, 3), (6, 6)]
    assert torch.load(last, weights_only=True)["global_step"] == 7  # and at the end
    assert sorted(p.name for p in last.parent.iterdir()) == ["last.ckpt"]  # no temporary file left
    assert trainer.checkpoint_callback.last_model_path == str(last)


# ---------------------------------------------------------------------------- prediction without Lightning
def test_the_predictor_takes_the_module_init_arguments_and_predicts_the_same(tmp_path):
    """``load_predictor`` (no Lightning) rebuilds the model a checkpoint holds with the same predictions as
    ``load_module``, and its init signature is ``CrossPoseModule``'s (so every checkpoint fits both)."""
    import inspect

    from semcorr.model.checkpoint import load_module, load_predictor
    from semcorr.model.module import CrossPoseModule
    from semcorr.model.predictor import CrossPosePredictor

    assert inspect.signature(CrossPosePredictor.__init__) == inspect.signature(CrossPoseModule.__init__)
    torch.manual_seed(0)
    dm = CrossPoseDataModule(synthetic_pairs=1, synthetic_feature_dim=6, num_points=32, batch_size=2, steps=3, val_transforms=2)
    module = CrossPoseModule(model_kwargs={"emb_dim": 32, "ff_dim": 64}, feature_dim=dm.feature_dim, lr=1e-3,
                             yaw_frame="none", length_scale=0.2)
    trainer = _trainer(tmp_path, max_steps=3, limit_val_batches=1, num_sanity_val_steps=0)
    trainer.fit(module, dm)
    ckpt = tmp_path / "m.ckpt"
    trainer.save_checkpoint(ckpt)
    lit, plain = load_module(ckpt), load_predictor(ckpt)
    assert isinstance(plain, CrossPosePredictor) and not isinstance(plain, CrossPoseModule)
    assert plain.hparams.length_scale == 0.2 and plain.hparams["feature_dim"] == dm.feature_dim
    assert not any(p.requires_grad for p in plain.parameters()) and not plain.training
    pair = dm.all_pairs()[0]
    args = (pair.points_a, pair.feats_a, pair.points_b, pair.feats_b)
    for yaws in (1, 4):
        np.testing.assert_allclose(plain.predict_transform(*args, yaws=yaws), lit.predict_transform(*args, yaws=yaws),
                                   atol=1e-6)
    with torch.no_grad():  # not vacuous: other weights predict otherwise
        for p in plain.model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    assert np.abs(plain.predict_transform(*args) - lit.predict_transform(*args)).max() > 1e-5


@pytest.mark.parametrize("model_name", ["semcorr", "taxpose"])
def test_batched_test_time_yaws_equal_one_pass_per_yaw(model_name):
    """The K turned copies through the model as one batch (the default), in chunks, or one forward pass
    each: the same merged transform to float rounding."""
    import semcorr.model.predictor as predictor_module
    from semcorr.model.predictor import CrossPosePredictor
    from semcorr.registry import create_model

    torch.manual_seed(1)
    small = create_model(model_name, feature_dim=4).contract_test_kwargs()
    small.pop("feature_dim")
    model = CrossPosePredictor(model=model_name, model_kwargs=small, feature_dim=4).eval()
    with torch.no_grad():  # give the (zero-initialised) residual heads a say: every part of the model counts
        for p in model.model.parameters():
            p.add_(0.1 * torch.randn_like(p))
    g = torch.Generator().manual_seed(2)
    pa = torch.randn(2, 48, 3, generator=g) * 0.04 + torch.tensor([0.15, 0.0, 0.0])
    pb = torch.randn(2, 40, 3, generator=g) * 0.05
    fa, fb = torch.randn(2, 48, 4, generator=g), torch.randn(2, 40, 4, generator=g)
    loop = model.predict_transform(pa, fa, pb, fb, yaws=8, batch_yaws=False)
    batched = model.predict_transform(pa, fa, pb, fb, yaws=8)
    # the reference, written out: each turned copy alone through the model, turned back, merged
    from semcorr.geometry import consensus_transform, yaw_transforms

    with torch.no_grad():
        pa_n, pb_n, frame = model._normalise(pa, pb, model._up(None, 2))
        estimates = []
        for Y in yaw_transforms(8, torch.float64):
            R = Y[:3, :3].float()
            T_turned = model.model(pa_n @ R.T, fa, pb_n @ R.T, fb).T_pred.double()
            estimates.append(Y.T @ T_turned @ Y)
        reference = model._to_metric_T(consensus_transform(pa_n.double(), torch.stack(estimates)),
                                       (frame[0].double(), frame[1].double()))
    tol = 1e-5 if model_name == "semcorr" else 1e-3  # DGCNN's k-NN may flip near-ties between batch layouts
    torch.testing.assert_close(loop, reference, atol=tol, rtol=0)
    torch.testing.assert_close(batched, reference, atol=tol, rtol=0)
    old = predictor_module.YAW_BATCH_ELEMENTS
    try:
        predictor_module.YAW_BATCH_ELEMENTS = 3 * 2 * 48 * 40  # chunks of 3 copies: 3 + 3 + 2
        torch.testing.assert_close(model.predict_transform(pa, fa, pb, fb, yaws=8), reference, atol=tol, rtol=0)
    finally:
        predictor_module.YAW_BATCH_ELEMENTS = old
    assert (model.predict_transform(pa, fa, pb, fb, yaws=1) - loop).abs().max() > 1e-4  # the yaws matter
