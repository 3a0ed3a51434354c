"""Training-time corruption of the descriptors (``CrossPoseDataset(feature_noise=S, feature_dropout=P)``, ``semcorr
bench --feature-noise S --feature-dropout P``): what a sample holds, and which models of a bench it changes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from semcorr.errors import InputError
from semcorr.model.data import CrossPoseDataset
from semcorr.model.synthetic import make_synthetic_pair

KW = dict(length=200, num_points=32, rotation="upright", seed=0, up_axis=np.array([0.0, 0.0, 1.0]))


def _unit_pair(C: int = 64):
    pair = make_synthetic_pair(seed=2, feature_dim=C, n_points=60)
    for feats in (pair.feats_a, pair.feats_b):
        feats /= np.linalg.norm(feats, axis=1, keepdims=True)  # the backbones' descriptors are unit vectors
    return pair


@pytest.mark.parametrize("noise", [0.25, 1.0])
def test_noise_turns_each_descriptor_by_about_its_norm_and_keeps_its_length(noise):
    pair = _unit_pair()
    clean, noisy = CrossPoseDataset([pair], **KW), CrossPoseDataset([pair], feature_noise=noise, **KW)
    angles = []
    for i in range(20):
        a, b = clean[i]["feats_a"], noisy[i]["feats_a"]
        torch.testing.assert_close(b.norm(dim=1), a.norm(dim=1))
        angles.append(torch.rad2deg(torch.arccos((a * b).sum(1).clamp(-1, 1))))
    turned = float(torch.cat(angles).median())
    assert abs(turned - np.degrees(np.arctan(noise))) < 6.0  # a noise of norm S on a unit vector: about atan(S)


def test_dropout_zeroes_whole_samples_at_its_rate():
    pair = _unit_pair()
    data = CrossPoseDataset([pair], feature_dropout=0.3, **KW)
    dropped = []
    for i in range(len(data)):
        item = data[i]
        zero_a, zero_b = bool(torch.all(item["feats_a"] == 0)), bool(torch.all(item["feats_b"] == 0))
        assert zero_a == zero_b  # both objects' descriptors, or neither
        dropped.append(zero_a)
    assert 0.2 < np.mean(dropped) < 0.4


def test_bench_flags_set_the_feature_methods_training_only(tmp_path):
    from semcorr.bench.command import parse
    from semcorr.bench.report import _feature_training_text
    from semcorr.bench.run import fit_config
    from semcorr.bench.workspace import Workspace

    cfg, _ = parse("mug-pour", ["--out", str(tmp_path), "--quick", "--feature-noise", "0.5", "--feature-dropout",
                                "0.25", "--methods", "semcorr-whole-sem,semcorr-whole,taxpose"])
    key = cfg.train_key("semcorr-whole-sem")
    assert key["feature_noise"] == 0.5 and key["feature_dropout"] == 0.25
    ws = Workspace(cfg, tmp_path / "ws")
    one = fit_config(ws, "semcorr-whole-sem", 0, {})
    assert (one.feature_noise, one.feature_dropout) == (0.5, 0.25)
    for method in ("semcorr-whole", "taxpose"):  # no descriptors: their models, and records, stay the same
        assert "feature_noise" not in cfg.train_key(method) and "feature_dropout" not in cfg.train_key(method)
        assert (fit_config(ws, method, 0, {}).feature_noise, fit_config(ws, method, 0, {}).feature_dropout) == (0, 0)
    text = _feature_training_text(cfg)  # the report's header says so
    assert "noise of norm 0.5" in text and "without descriptors with probability 0.25" in text
    plain, _ = parse("mug-pour", ["--out", str(tmp_path), "--quick", "--methods", "semcorr-whole-sem"])
    assert not {"feature_noise", "feature_dropout"} & set(plain.train_key("semcorr-whole-sem"))  # off: records valid
    assert _feature_training_text(plain) == ""


@pytest.mark.parametrize("args, match", [
    (["--feature-noise", "-0.1"], "--feature-noise must be a norm >= 0"),
    (["--feature-noise", "nan"], "--feature-noise must be a norm >= 0"),
    (["--feature-dropout", "1"], r"--feature-dropout must be a probability in \[0, 1\)"),
    (["--feature-dropout", "0.2", "--methods", "semcorr-cue,taxpose"], "semcorr-cue carry the region cue"),
    (["--feature-noise", "0.2", "--methods", "semcorr-cue"], "run those without --feature-noise"),
])
def test_bad_flags_are_named(tmp_path, args, match):
    from semcorr.bench.command import parse

    with pytest.raises(InputError, match=match):
        parse("mug-pour", ["--out", str(tmp_path), *args])
