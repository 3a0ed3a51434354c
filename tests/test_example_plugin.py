"""The out-of-tree example plugin distribution is discovered through its entry points."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "plugins" / "examples" / "semcorr-example-backbone"


@pytest.mark.slow
def test_example_distribution_installed_into_a_fresh_target_is_listed(tmp_path):
    target = tmp_path / "site"
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
         "--target", str(target), str(EXAMPLE)],
        check=True, capture_output=True, text=True,
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    code = "import sys; from semcorr.cli import main; sys.exit(main(['plugins', 'list', '--json', '--kind', 'backbones']))"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, env=env, cwd=tmp_path)
    rows = {r["name"]: r for r in json.loads(out.stdout)["backbones"]}
    row = rows["colour_gradient.example"]
    assert row["aliases"] == ["colour_gradient"]
    assert row["distribution"] == "semcorr-example-backbone" and row["version"] == "0.1.0"
    assert row["object"] == "semcorr_example_backbone:ColourGradientBackbone"
    assert row["conflicts"] == []


def test_example_backbone_passes_the_contract_suite():
    from semcorr.testing import check_plugin
    from semcorr.testing.backbones import config_variants

    backbone = check_plugin("backbones", "colour_gradient")
    assert backbone.feature_dim == 14
    # the suite builds one variant per option; passing means config() tells each one apart
    assert [v.label for v in config_variants(type(backbone))] == ["patch_size", "stride", "bins"]

