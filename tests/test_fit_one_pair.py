"""``benchmarks/fit_one_pair.py``: one synthetic pair, fixed or resampled points, every model it names."""

from __future__ import annotations

import json
import math

import pytest
import torch
from scripts import benchmark_script


def _script():
    return benchmark_script("fit_one_pair")


def test_the_pair_is_seeded_and_shaped_as_documented():
    script = _script()
    a1, b1 = script.synthetic_pair(500, torch.Generator().manual_seed(3))
    a2, b2 = script.synthetic_pair(500, torch.Generator().manual_seed(3))
    assert torch.equal(a1, a2) and torch.equal(b1, b2) and a1.shape == b1.shape == (500, 3)
    assert 0.0 <= float(a1[:, 2].min()) and float(a1[:, 2].max()) <= 0.1 + 1e-6  # the mug: 10 cm tall
    assert float(b1[:, 2].max()) <= 0.3 + 1e-6 and float(b1[:, 2].max()) > 0.25  # the pole: 30 cm
    a3, b3 = script.synthetic_pair(500, torch.Generator().manual_seed(3), bottom=True)
    disc = a3[-100:] - torch.tensor([0.3, 0.1, 0.0])
    assert torch.equal(b3, b1) and torch.equal(a3[:400], a1[:400])  # only the last fifth of A moves
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    script.synthetic_pair(500, g1)
    script.synthetic_pair(500, g2, bottom=True)
    assert torch.equal(torch.rand(4, generator=g1), torch.rand(4, generator=g2))  # the goal drawn next: the same
    assert float(disc[:, 2].abs().max()) < 1e-6 and float(disc[:, :2].norm(dim=-1).max()) <= 0.04 + 1e-6


def test_writes_one_row_per_model_and_sampling(tmp_path, capsys):
    out = tmp_path / "fit.json"
    args = ["--models", "semcorr_vn", "--steps", "3", "--num-points", "32", "--pool", "64", "--eval-draws", "2",
            "--model-kwargs", json.dumps({"semcorr_vn": {"emb_dim": 16, "vn_widths": [4, 8], "edge_k": 4,
                                                         "edge_pool": 16, "ff_dim": 16}}), "--out", str(out)]
    assert _script().main(args) == 0
    report = json.loads(out.read_text())
    assert [(r["model"], r["sampling"]) for r in report["results"]] == [("semcorr_vn", "fixed"),
                                                                         ("semcorr_vn", "resampled")]
    for r in report["results"]:
        assert math.isfinite(r["final_loss"]) and 0.0 <= r["rot_err_deg_median"] <= 180.0
        assert r["trans_err_mm_median"] >= 0.0 and r["model_kwargs"]["emb_dim"] == 16
    fixed, resampled = report["results"]
    assert fixed["frame_spread_deg"] < 0.1  # the same points give the same frame
    assert resampled["frame_spread_deg"] > fixed["frame_spread_deg"]  # a new draw moves it (untrained)
    assert "resampled" in capsys.readouterr().out


def test_frame_spread_is_only_reported_for_object_frames(tmp_path):
    out = tmp_path / "fit.json"
    small = {"emb_dim": 16, "vn_widths": [4, 8], "edge_k": 4, "edge_pool": 16, "ff_dim": 16}
    args = ["--models", "semcorr_vn", "--sampling", "fixed", "--steps", "1", "--num-points", "32", "--pool", "64",
            "--eval-draws", "2", "--model-kwargs", json.dumps({"semcorr_vn": {**small, "invariant_frame": "point"}}),
            "--out", str(out)]
    assert _script().main(args) == 0
    assert json.loads(out.read_text())["results"][0]["frame_spread_deg"] is None


@pytest.mark.parametrize("bad", [["--steps", "0"], ["--num-points", "64", "--pool", "32"]])
def test_bad_arguments_exit_with_usage(bad):
    with pytest.raises(SystemExit) as err:
        _script().main(bad)
    assert err.value.code == 2
