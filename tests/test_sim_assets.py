"""Procedural assets: mugs (two families), convex parts, textures, racks, user objects."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from semcorr.sim import assets as A
from semcorr.sim.pour import ball_grid
from semcorr.sim.textures import random_texture, save_texture


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("assets")


@pytest.fixture(scope="module")
def mugs(cache):
    return {fam: A.generate_mugs(fam, 2, seed=0, cache_dir=cache) for fam in A.FAMILIES}


def _in_range(family: str, params: A.MugParams) -> list[str]:
    bad = [k for k, (lo, hi) in A.MUG_RANGES[family].items() if not lo <= getattr(params, k) <= hi]
    return bad + ([] if params.handle_style == A.HANDLE_STYLE[family] else ["handle_style"])


@pytest.mark.parametrize("family", A.FAMILIES)
def test_generated_mugs_are_watertight_and_match_params(mugs, family):
    for asset in mugs[family]:
        params = A.MugParams(**asset.params)
        assert _in_range(family, params) == []
        mesh = trimesh.load(asset.mesh_path, force="mesh")
        assert mesh.is_watertight and mesh.is_volume
        lo, hi = mesh.bounds
        assert abs(lo[2]) < 1e-6 and abs(hi[2] - params.height) < 1e-4  # bottom at z = 0, rim at height
        assert hi[0] > params.body_radius + params.handle_reach  # handle sticks out along +x ...
        assert -lo[0] < params.body_radius * max(params.taper, 1) + params.rim_width + 1e-3  # ... not along -x
        assert abs(lo[1] + hi[1]) < 1e-3  # symmetric about the xz-plane
        g = asset.geometry
        assert g.floor_height == pytest.approx(params.floor) and g.rim_height == pytest.approx(params.height)
        assert g.inner_radius_top == pytest.approx(params.body_radius * params.taper - params.wall)
        # the cavity is open: the mesh's volume is well below that of the solid outer body
        assert mesh.volume < 0.5 * np.pi * params.body_radius**2 * params.height
        assert 0.1 < g.mass < 0.5


def test_families_are_distinct():
    ratio = {f: [p.height / p.body_radius for p in (A.sample_mug_params(f, i, 0) for i in range(40))]
             for f in A.FAMILIES}
    assert max(ratio["train"]) < min(ratio["test"])  # test mugs are taller / narrower
    assert A.HANDLE_STYLE["train"] != A.HANDLE_STYLE["test"]
    p_train, p_test = A.sample_mug_params("train", 0, 0), A.sample_mug_params("test", 0, 0)
    assert p_train != p_test


def test_params_are_seeded_and_prefix_stable(cache):
    assert A.sample_mug_params("train", 3, seed=5) == A.sample_mug_params("train", 3, seed=5)
    assert A.sample_mug_params("train", 3, seed=5) != A.sample_mug_params("train", 3, seed=6)
    assert A.sample_mug_params("train", 1, 0) != A.sample_mug_params("train", 2, 0)
    with pytest.raises(ValueError, match="unknown mug family"):
        A.sample_mug_params("val", 0, 0)


def test_generation_is_cached(mugs, cache):
    first = mugs["train"][0]
    stamp = first.mesh_path.stat().st_mtime_ns
    again = A.generate_mug("train", 0, seed=0, cache_dir=cache)
    assert again.mesh_path == first.mesh_path and again.mesh_path.stat().st_mtime_ns == stamp
    info = json.loads((first.mesh_path.parent / "asset.json").read_text())
    assert info["meta"]["family"] == "train" and A.ObjectAsset.from_json(info).geometry == first.geometry


def test_moved_cache_is_reused(tmp_path):
    import shutil

    old = A.generate_mug("test", 1, seed=0, cache_dir=tmp_path / "old")
    stamp = old.mesh_path.stat().st_mtime_ns
    shutil.move(tmp_path / "old", tmp_path / "new")
    moved = A.generate_mug("test", 1, seed=0, cache_dir=tmp_path / "new")
    assert moved.mesh_path.is_relative_to(tmp_path / "new") and moved.mesh_path.stat().st_mtime_ns == stamp
    assert moved.parts_path.exists() and moved.texture_path.exists()


@pytest.mark.parametrize("family", A.FAMILIES)
def test_cavities_hold_100_balls(family):
    for i in range(30):
        p = A.sample_mug_params(family, i, 0)
        g = A.mug_geometry(p, trimesh.creation.box())  # the box only feeds mass / centre of mass, unused here
        assert len(ball_grid(g, None, 0.005)) >= 100, (family, i, p)


def _hulls(parts_path):
    text = parts_path.read_text().split("o part_")[1:]
    hulls = []
    for block in text:
        v = np.array([[float(x) for x in ln.split()[1:]] for ln in block.splitlines() if ln.startswith("v ")])
        hulls.append(ConvexHull(v))
    return hulls


def _inside_any(hulls, pts, tol):
    inside = np.zeros(len(pts), bool)
    for h in hulls:
        inside |= np.all(pts @ h.equations[:, :3].T + h.equations[:, 3] <= tol, axis=1)
    return inside


@pytest.mark.parametrize("family", A.FAMILIES)
def test_convex_parts_cover_the_mug_and_keep_the_handle_open(mugs, family):
    asset = mugs[family][0]
    mesh = trimesh.load(asset.mesh_path, force="mesh")
    hulls = _hulls(asset.parts_path)
    surface = trimesh.sample.sample_surface(mesh, 3000, seed=0)[0]
    assert _inside_any(hulls, surface, tol=5e-4).mean() > 0.99  # parts cover the surface (chord error < 0.5 mm)
    g = asset.geometry
    free = np.array([g.handle_center,  # the handle opening
                     [0, 0, 0.5 * (g.floor_height + g.rim_height)],  # the cavity
                     [0.5 * g.inner_radius_top, 0, g.rim_height - 0.002]])
    assert not _inside_any(hulls, free, tol=0.0).any()
    union_volume = sum(h.volume for h in hulls)
    assert union_volume > mesh.volume * 0.97  # overlapping parts: at least the mesh volume


def test_rack_generation(cache):
    rack = A.generate_rack(0, seed=0, cache_dir=cache, n_pegs=2)
    params = A.rack_params(rack)
    assert len(params.pegs) == 2
    for peg in params.pegs:
        lo, hi = A.RACK_RANGES["peg_length"]
        assert lo <= peg.length <= hi and 0.17 <= peg.height <= params.post_height - 0.03
        start, d = peg.start_and_direction()
        assert np.isclose(np.linalg.norm(d), 1) and d[2] > 0  # pegs point upwards
    yaw = [pg.yaw for pg in params.pegs]
    assert abs(np.cos(yaw[0] - yaw[1]) + 1) < 1e-6  # two pegs opposite each other
    assert trimesh.load(rack.mesh_path, force="mesh").is_watertight
    # same seed with n_pegs given keeps the other draws
    assert A.sample_rack_params(0, 0, n_pegs=2).post_height == A.sample_rack_params(0, 0).post_height
    with pytest.raises(ValueError, match="n_pegs"):
        A.sample_rack_params(0, 0, n_pegs=0)


def test_textures_are_seeded_and_distinct(tmp_path):
    a = random_texture(np.random.default_rng(1), 64)
    assert a.shape == (64, 64, 3) and a.dtype == np.uint8
    assert np.array_equal(a, random_texture(np.random.default_rng(1), 64))
    b = random_texture(np.random.default_rng(2), 64)
    assert np.abs(a.astype(int) - b).mean() > 10
    assert a.std() > 5  # not a flat colour
    from PIL import Image

    path = save_texture(a, tmp_path / "t.png")
    assert np.array_equal(np.asarray(Image.open(path)), a)
    with pytest.raises(ValueError, match="uint8"):
        save_texture(a.astype(float), tmp_path / "bad.png")


def test_train_and_test_textures_differ(mugs):
    from PIL import Image

    tex = [np.asarray(Image.open(m.texture_path)).astype(int) for f in A.FAMILIES for m in mugs[f]]
    for i in range(len(tex)):
        for j in range(i + 1, len(tex)):
            assert np.abs(tex[i] - tex[j]).mean() > 5


def test_user_object_validation(tmp_path, mugs):
    with pytest.raises(ValueError, match="does not exist"):
        A.user_object(tmp_path / "nope.obj")
    bad = tmp_path / "thing.stl"
    bad.write_text("solid")
    with pytest.raises(ValueError, match=r"\.obj or \.urdf"):
        A.user_object(bad)
    user = A.user_object(mugs["train"][0].mesh_path, decompose=False)
    assert user.kind == "user" and user.parts_path is None
    with pytest.raises(ValueError, match="geometry"):
        user.require_geometry("pour_pose")
    with pytest.raises(ValueError, match="out of physical range"):
        A.make_mug_mesh(dataclasses.replace(A.sample_mug_params("train", 0, 0), wall=0.02))


def test_mug_pairs_are_all_ordered_pairs(mugs, cache):
    from semcorr.sim.demos import mug_pairs

    pairs = mug_pairs("test", 2, seed=0, cache_dir=cache)
    assert [(a.name, b.name) for a, b in pairs] == [(a.name, b.name) for a in mugs["test"] for b in mugs["test"]]
