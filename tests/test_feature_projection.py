"""The descriptors' projection onto their principal directions (``CrossPoseModule(feature_pca=k)``, ``semcorr bench
--feature-pca K``): fitted on the training pairs, per object, kept in the checkpoint, applied in training and
prediction alike."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from semcorr.errors import InputError
from semcorr.model.data import CrossPoseDataModule
from semcorr.model.synthetic import make_synthetic_pair

SMALL = {"emb_dim": 32, "heads": 4, "ff_dim": 64}


def _trainer(tmp_path, steps: int = 3):
    import lightning as L

    return L.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                     accelerator="cpu", default_root_dir=str(tmp_path), max_steps=steps, limit_val_batches=0,
                     num_sanity_val_steps=0)


def _low_rank_pair(seed: int, C: int = 12, rank_a: int = 2, rank_b: int = 3, n: int = 60):
    """A synthetic pair whose A descriptors lie in a ``rank_a``-dimensional affine subspace of R^C and B's in a
    ``rank_b``-dimensional one (other subspaces, other means); returns (pair, (mean, basis) of A, of B)."""
    rng = np.random.default_rng(seed)
    pair = make_synthetic_pair(seed=seed, feature_dim=C, n_points=n)

    def draw(rows: int, rank: int):
        basis = np.linalg.qr(rng.normal(size=(C, rank)))[0]
        mean = rng.normal(size=C)
        coeffs = rng.normal(size=(rows, rank)) * np.arange(rank, 0, -1)  # distinct variances: a unique order
        return (mean + coeffs @ basis.T).astype(np.float32), mean, basis

    fa, ma, ba = draw(len(pair.points_a), rank_a)
    fb, mb, bb = draw(len(pair.points_b), rank_b)
    return replace(pair, feats_a=fa, feats_b=fb), (ma, ba), (mb, bb)


def _module(feature_dim: int, k: int, **kwargs):
    from semcorr.model.module import CrossPoseModule

    return CrossPoseModule(model="semcorr", model_kwargs=SMALL, feature_dim=feature_dim, feature_pca=k, **kwargs)


def test_fit_finds_each_objects_own_mean_and_subspace():
    pair, (ma, ba), (mb, bb) = _low_rank_pair(0)
    module = _module(12, 3)
    assert module.model.feature_dim == 3  # the model is built for the projected width
    module.fit_feature_projection([pair])
    assert bool(module.feature_projection_fitted)
    for side, mean, true, rank in (("a", ma, ba, 2), ("b", mb, bb, 3)):
        feats = getattr(pair, f"feats_{side}").astype(np.float64)
        np.testing.assert_allclose(getattr(module, f"feature_mean_{side}").numpy(), feats.mean(0), atol=1e-5)
        basis = getattr(module, f"feature_basis_{side}").double().numpy()
        found = basis[:, :rank]
        np.testing.assert_allclose(found.T @ found, np.eye(rank), atol=1e-6)  # orthonormal directions
        np.testing.assert_allclose(found @ found.T, true @ true.T, atol=1e-5)  # the subspace the descriptors span
        np.testing.assert_allclose(basis[:, rank:], 0.0)  # past the rank: zero directions
        # the largest entry of every direction is positive: the same basis on every machine
        assert (found[np.abs(found).argmax(0), np.arange(rank)] > 0).all()
        # projecting and mapping back gives the descriptors again (they lie in the subspace)
        projected = module._project_features(torch.from_numpy(feats), side).numpy()
        np.testing.assert_allclose(projected @ basis.T + feats.mean(0), feats, atol=1e-4)


def test_training_and_checkpoint_use_the_projection(tmp_path):
    from semcorr.model.checkpoint import load_predictor

    torch.manual_seed(0)
    pair, _, _ = _low_rank_pair(1)
    dm = CrossPoseDataModule(num_points=32, batch_size=2, steps=3, seed=0)
    dm.add_pairs([pair])
    module = _module(12, 4, lr=1e-3)
    trainer = _trainer(tmp_path)
    trainer.fit(module, dm)
    assert bool(module.feature_projection_fitted)  # fitted when the fit started
    ckpt = tmp_path / "m.ckpt"
    trainer.save_checkpoint(ckpt)
    predictor = load_predictor(ckpt)
    assert predictor.hparams.feature_pca == 4 and predictor.model.feature_dim == 4
    for side in ("a", "b"):
        torch.testing.assert_close(getattr(predictor, f"feature_basis_{side}"), getattr(module, f"feature_basis_{side}"))
    args = (pair.points_a, pair.feats_a, pair.points_b, pair.feats_b)
    T_module, T_loaded = module.predict_transform(*args), predictor.predict_transform(*args)
    np.testing.assert_allclose(T_module, T_loaded, atol=1e-6)
    # the prediction reads the projected descriptors: another projection gives another pose
    with torch.no_grad():
        predictor.feature_basis_a.mul_(-1.0)
    assert np.abs(predictor.predict_transform(*args) - T_module).max() > 1e-6
    # a resumed fit keeps the projection it has
    before = module.feature_basis_b.clone()
    other, _, _ = _low_rank_pair(2)
    dm2 = CrossPoseDataModule(num_points=32, batch_size=2, steps=3, seed=0)
    dm2.add_pairs([other])
    _trainer(tmp_path).fit(module, dm2)
    torch.testing.assert_close(module.feature_basis_b, before)


def test_unfitted_projection_is_a_clear_error():
    pair, _, _ = _low_rank_pair(3)
    module = _module(12, 2)
    with pytest.raises(InputError, match="never fitted"):
        module.predict_transform(pair.points_a, pair.feats_a, pair.points_b, pair.feats_b)
    with pytest.raises(InputError, match="there are none"):
        module.fit_feature_projection([])


@pytest.mark.parametrize("kwargs, match", [
    ({"feature_dim": 0, "feature_pca": 4}, "geometry only"),
    ({"feature_dim": 12, "feature_pca": 13}, "at most 12"),
    ({"feature_dim": 12, "feature_pca": -1}, ">= 0"),
    ({"feature_dim": 13, "feature_pca": 4, "objects": "cue"}, "cue"),
])
def test_bad_arguments_are_named(kwargs, match):
    from semcorr.model.module import CrossPoseModule
    from semcorr.model.predictor import CrossPosePredictor

    for cls in (CrossPoseModule, CrossPosePredictor):
        with pytest.raises(InputError, match=match):
            cls(model="semcorr", model_kwargs=SMALL, **kwargs)


def test_off_by_default_registers_nothing():
    from semcorr.model.module import CrossPoseModule

    module = CrossPoseModule(model="semcorr", model_kwargs=SMALL, feature_dim=12)
    assert module.model.feature_dim == 12
    assert not any(name.startswith("feature_") for name, _ in module.named_buffers())


def test_bench_flag_sets_the_feature_methods_training_key_only(tmp_path):
    from semcorr.bench.command import parse

    cfg, _ = parse("mug-pour", ["--out", str(tmp_path), "--quick", "--feature-pca", "8",
                                "--methods", "semcorr,semcorr-nosem,taxpose"])
    assert cfg.profile.feature_pca == 8
    assert cfg.train_key("semcorr")["feature_pca"] == 8
    for method in ("semcorr-nosem", "taxpose"):  # no descriptors: their models, and records, stay the same
        assert "feature_pca" not in cfg.train_key(method)
    plain, _ = parse("mug-pour", ["--out", str(tmp_path), "--quick", "--methods", "semcorr"])
    assert "feature_pca" not in plain.train_key("semcorr")  # off: earlier records stay valid
    with pytest.raises(InputError, match="--feature-pca"):
        parse("mug-pour", ["--out", str(tmp_path), "--feature-pca", "-2"])
    with pytest.raises(InputError, match="semcorr-cue"):
        parse("mug-pour", ["--out", str(tmp_path), "--feature-pca", "4", "--methods", "semcorr-cue,taxpose"])
