"""Bad input to `semcorr predict` and to the data format: always one clean error line that names the file,
field or flag, exit status 2, nothing written, never a traceback; and, property-based, random bytes, JSON
and depth arrays always give a :class:`~semcorr.errors.SemcorrError` or a valid load, never another
exception.

The inputs are small synthetic ones (a 64x48 demonstration and scene, an untrained geometry-only
checkpoint), so every case runs in well under a second: everything given is checked before any model or
backbone is loaded.
"""

from __future__ import annotations

import io
import json
import shutil
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from PIL import Image

from semcorr.cli import main
from semcorr.errors import CheckpointError, SemcorrError
from semcorr.perception.io import (DataFormatError, load_demonstration, load_scene, save_demonstration,
                                   save_scene)
from semcorr.types import Demonstration, Intrinsics, RGBDFrame, Scene

H, W = 48, 64
INTR = Intrinsics(fx=60.0, fy=60.0, cx=31.5, cy=23.5, width=W, height=H)
PROPERTY = settings(max_examples=30, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow])


# ------------------------------------------------------------------------------------------ inputs
def _frame(rng: np.random.Generator, shift: int = 0) -> RGBDFrame:
    depth = np.full((H, W), 1.0, np.float32) + rng.normal(0, 0.002, (H, W)).astype(np.float32)
    depth[10:20, 5 + shift:15 + shift] = 0.7
    depth[25:40, 40:55] = 0.8
    return RGBDFrame(rng.integers(0, 255, (H, W, 3), dtype=np.uint8), depth)


def _masks() -> tuple[np.ndarray, np.ndarray]:
    a, b = np.zeros((H, W), bool), np.zeros((H, W), bool)
    a[10:20, 5:15] = True
    b[25:40, 40:55] = True
    return a, b


def _checkpoint_dict(**hparams) -> dict:
    from lightning import __version__

    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(0)
    module = CrossPoseModule(model_kwargs={"emb_dim": 16, "ff_dim": 16}, feature_dim=0, **hparams)
    return {"epoch": 0, "global_step": 0, "pytorch-lightning_version": __version__,
            "state_dict": module.state_dict(), "hparams_name": "kwargs", "hyper_parameters": dict(module.hparams)}


def _save(obj, path: Path) -> Path:
    torch.save(obj, path)
    return path


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    """A valid demonstration, scene and checkpoint (checked valid here, so each case breaks one thing)."""
    root = tmp_path_factory.mktemp("bad_input")
    rng = np.random.default_rng(0)
    frames = [_frame(rng, t) for t in range(3)]
    a, b = _masks()
    poses = np.repeat(np.eye(4)[None], 3, 0)
    poses[:, 2, 3] = 0.8
    save_demonstration(Demonstration(frames, INTR, a, b, poses, poses.copy(), "demo", {"task": "test"}), root / "demo")
    save_scene(Scene(_frame(rng), INTR, a, b, "scene", {}), root / "scene")
    _save(_checkpoint_dict(), root / "model.ckpt")
    load_demonstration(root / "demo")
    load_scene(root / "scene")
    from semcorr.model.checkpoint import load_module

    load_module(root / "model.ckpt")
    return root


@dataclass
class Work:
    """A copy of the pristine inputs for one case, and the command line built from them."""

    root: Path
    ckpt: Path
    demo: Path
    scenes: list[Path]
    out: Path | None
    extra: list[str] = field(default_factory=list)

    def argv(self) -> list[str]:
        args = ["predict", "--ckpt", str(self.ckpt), "--demo", str(self.demo), "--scene", *map(str, self.scenes)]
        if self.out is not None:
            args += ["--out", str(self.out)]
        return args + self.extra

    def scene_json(self, edit: Callable[[dict], None], scene: Path | None = None) -> None:
        _edit_json((scene or self.scenes[0]) / "scene.json", edit)

    def demo_json(self, edit: Callable[[dict], None]) -> None:
        _edit_json(self.demo / "demo.json", edit)


def _edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    spec = json.loads(path.read_text())
    edit(spec)
    path.write_text(json.dumps(spec))


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


def _ckpt_edit(w: Work, edit: Callable[[dict], None]) -> None:
    ckpt = torch.load(w.ckpt, weights_only=True)
    edit(ckpt)
    _save(ckpt, w.ckpt)


def _second_scene(w: Work, name: str, parent: str = "") -> Path:
    dest = w.root / parent / name if parent else w.root / name
    dest.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(w.scenes[0], dest)
    w.scenes.append(dest)
    return dest


def _negative_depth(w: Work) -> None:
    scene = load_scene(w.scenes[0])
    depth = scene.frame.depth.copy()
    shutil.rmtree(w.scenes[0])
    save_scene(scene, w.scenes[0], depth_encoding="npy_float32")
    depth[0, :7] = -0.5
    np.save(w.scenes[0] / "depth.npy", depth)


def _no_table(w: Work) -> None:
    scene = load_scene(w.scenes[0])
    d = scene.frame.depth
    flipped = np.where(d > 0, 2.0 * d[d > 0].mean() - d, 0.0).astype(np.float32)  # the plane in front
    shutil.rmtree(w.scenes[0])
    save_scene(Scene(RGBDFrame(scene.frame.color, flipped), INTR, scene.mask_a, scene.mask_b, "scene"), w.scenes[0])


def _tiny_mask(w: Work) -> None:
    m = np.zeros((H, W), np.uint8)
    m[12:14, 7:9] = 255  # 4 pixels on valid depth: too few points for a cloud
    Image.fromarray(m).save(w.scenes[0] / "mask_manipulator.png")


def _out_under_a_file(w: Work) -> None:
    (w.root / "f").write_text("x")
    w.out = w.root / "f" / "out"


def _scene_output_is_a_file(w: Work) -> None:
    w.out = None
    (w.scenes[0] / "predictions").write_text("x")


def _scene_is_a_file(w: Work) -> None:
    (w.root / "s.json").write_text("{}")
    w.scenes[0] = w.root / "s.json"


def _two_bad_scenes(w: Work) -> None:
    (_second_scene(w, "b") / "color.png").write_text("x")
    (w.scenes[0] / "scene.json").unlink()


def _without_meta(w: Work) -> None:
    """Valid: "meta" is optional; the unknown part matcher is then the first problem found."""
    w.demo_json(lambda s: s.pop("meta"))
    w.scene_json(lambda s: s.pop("meta"))
    w.extra += ["--part-matcher", "no_such_matcher"]


def _whole_objects_model(w: Work) -> None:
    _save(_checkpoint_dict(objects="whole"), w.ckpt)
    w.extra += ["--novel-roi", "matcher"]


@dataclass
class Case:
    name: str
    setup: Callable[[Work], None]
    message: str  # substring of the one error line; {root} is the case's folder
    code: int = 2


def _set(attr: str, value):
    return lambda w: setattr(w, attr, value(w))


CASES = [
    # -------- the checkpoint
    Case("ckpt-missing", _set("ckpt", lambda w: w.root / "nope.ckpt"), "checkpoint {root}/nope.ckpt: no such file"),
    Case("ckpt-folder", _set("ckpt", lambda w: w.root), "checkpoint {root}: is a folder"),
    Case("ckpt-empty", lambda w: w.ckpt.write_bytes(b""), "model.ckpt: the file is empty"),
    Case("ckpt-truncated", lambda w: _truncate(w.ckpt), "model.ckpt: truncated or not a PyTorch file"),
    Case("ckpt-first-bytes-only", lambda w: _truncate(w.ckpt, 0.01), "model.ckpt: truncated or not a PyTorch file"),
    Case("ckpt-random-bytes", lambda w: w.ckpt.write_bytes(np.random.default_rng(1).bytes(4096)),
         "model.ckpt: truncated or not a PyTorch file"),
    Case("ckpt-text", lambda w: w.ckpt.write_text("epoch=3\n"), "model.ckpt: truncated or not a PyTorch file"),
    Case("ckpt-bare-state-dict", lambda w: _save(torch.nn.Linear(2, 2).state_dict(), w.ckpt),
         "model.ckpt: not a Lightning checkpoint: a bare state_dict"),
    Case("ckpt-pickled-module", lambda w: _save(torch.nn.Linear(2, 2), w.ckpt),
         "model.ckpt: holds Python objects other than tensors"),
    Case("ckpt-not-a-dict", lambda w: _save([1, 2, 3], w.ckpt), "model.ckpt: not a Lightning checkpoint: it holds a list"),
    Case("ckpt-no-hyper-parameters", lambda w: _ckpt_edit(w, lambda c: c.pop("hyper_parameters")),
         "model.ckpt: not a semcorr checkpoint: no hyper_parameters"),
    Case("ckpt-no-lightning-version", lambda w: _ckpt_edit(w, lambda c: c.pop("pytorch-lightning_version")),
         "model.ckpt: not a Lightning checkpoint: no pytorch-lightning_version"),
    Case("ckpt-other-class-hparams", lambda w: _ckpt_edit(w, lambda c: c["hyper_parameters"].update(hidden_size=8)),
         "written by another model class: its hyper-parameters hidden_size are not CrossPoseModule's"),
    Case("ckpt-other-class-path",
         lambda w: _ckpt_edit(w, lambda c: c["hyper_parameters"].update(_class_path="my_pkg.OtherModule")),
         "written by another model class (my_pkg.OtherModule)"),
    Case("ckpt-other-class-weights",
         lambda w: _ckpt_edit(w, lambda c: c.update(state_dict={"net.weight": torch.zeros(2, 2)}, hyper_parameters={})),
         "written by another model class: weights net.weight are not those of a CrossPoseModule"),
    Case("ckpt-weights-do-not-fit",
         lambda w: _ckpt_edit(w, lambda c: c["hyper_parameters"].update(model_kwargs={"emb_dim": 32, "ff_dim": 16})),
         "model.ckpt: its weights do not fit the model its hyper-parameters describe"),
    Case("ckpt-nan-weights",
         lambda w: _ckpt_edit(w, lambda c: next(iter(c["state_dict"].values())).fill_(float("nan"))),
         "holds NaN or inf (the training diverged)"),
    Case("ckpt-unknown-model-plugin", lambda w: _ckpt_edit(w, lambda c: c["hyper_parameters"].update(model="no_such")),
         "model.ckpt: cannot rebuild its model: unknown model 'no_such'"),
    Case("ckpt-bad-hyper-parameter", lambda w: _ckpt_edit(w, lambda c: c["hyper_parameters"].update(length_scale=-1.0)),
         "its hyper-parameters do not build a CrossPoseModule ("),
    Case("ckpt-features-without-backbone", lambda w: _ckpt_edit(w, _features_without_backbone),
         "does not say which backbone made them"),
    # -------- where the predictions go
    Case("out-is-a-file", lambda w: w.out.write_text("x"), "--out {root}/out: exists and is a file"),
    Case("out-under-a-file", _out_under_a_file, "{root}/f is a file, so the folder cannot be created"),
    Case("scene-output-is-a-file", _scene_output_is_a_file,
         "output folder {root}/scene/predictions: exists and is a file"),
    Case("scene-names-collide", lambda w: _second_scene(w, "scene", "other"),
         "has the same folder name 'scene' as --scene {root}/scene"),
    Case("scene-given-twice", lambda w: w.scenes.append(w.scenes[0]), "--scene {root}/scene: given twice"),
    # -------- the scenes
    Case("scene-missing", _set("scenes", lambda w: [w.scenes[0], w.root / "sceen"]),
         "--scene {root}/sceen: {root}/sceen: no such folder"),
    Case("scene-is-a-file", _scene_is_a_file, "--scene {root}/s.json: {root}/s.json: not a folder"),
    Case("scene-json-missing", lambda w: (w.scenes[0] / "scene.json").unlink(), "scene.json: file not found"),
    Case("scene-json-invalid", lambda w: (w.scenes[0] / "scene.json").write_text("{'format': 1"),
         "scene.json: not valid JSON"),
    Case("scene-json-binary", lambda w: (w.scenes[0] / "scene.json").write_bytes(b"\x89PNG\r\n\x1a\n"),
         "scene.json: not UTF-8 text"),
    Case("scene-json-not-an-object", lambda w: (w.scenes[0] / "scene.json").write_text("[1, 2]"),
         "scene.json: top level must be a JSON object"),
    Case("scene-wrong-format", lambda w: w.scene_json(lambda s: s.update(format="semcorr.demo/1")),
         'scene.json: unknown "format" \'semcorr.demo/1\''),
    Case("scene-mask-typo", lambda w: w.scene_json(lambda s: s.update(mask=s.pop("masks"))),
         'scene.json: unknown field "mask" in the top level; did you mean "masks"?'),
    Case("scene-role-typo", lambda w: w.scene_json(lambda s: s["masks"].update(manipulandun=s["masks"].pop("manipulandum"))),
         'unknown field "masks.manipulandun" in "masks"; did you mean "manipulandum"?'),
    Case("scene-intrinsics-typo", lambda w: w.scene_json(lambda s: s["intrinsics"].update(fx_=s["intrinsics"].pop("fx"))),
         'unknown field "intrinsics.fx_" in "intrinsics"; did you mean "fx"?'),
    Case("scene-huge-number", lambda w: w.scene_json(lambda s: s["intrinsics"].update(width=10 ** 400)),
         '"intrinsics.width" must be a positive integer number of pixels'),
    Case("scene-color-truncated", lambda w: _truncate(w.scenes[0] / "color.png"),
         'color.png (field "color" of scene.json): the colour image cannot be decoded'),
    Case("scene-color-not-an-image", lambda w: (w.scenes[0] / "color.png").write_text("<html>"),
         'color.png (field "color" of scene.json): not an image file'),
    Case("scene-depth-truncated", lambda w: _truncate(w.scenes[0] / "depth.png"),
         'depth.png (field "depth_file" of scene.json): the depth PNG cannot be decoded'),
    Case("scene-mask-truncated", lambda w: _truncate(w.scenes[0] / "mask_manipulandum.png"),
         'mask_manipulandum.png (field "masks.manipulandum" of scene.json): the mask cannot be decoded'),
    Case("scene-negative-depth", _negative_depth,
         'depth.npy (field "depth_file" of scene.json): 7 of 3072 depth pixels are negative (min -0.5 m)'),
    Case("scene-identical-masks",
         lambda w: w.scene_json(lambda s: s["masks"].update(manipulandum=s["masks"]["manipulator"])),
         "scene.json, masks: the manipulator and manipulandum masks are identical"),
    Case("scene-no-table", _no_table, "--scene {root}/scene: scene 'scene': cannot find the table plane"),
    Case("scene-mask-too-small", _tiny_mask, "--scene {root}/scene: "),
    Case("two-bad-scenes", _two_bad_scenes, "(and 1 more bad scene: {root}/b)"),
    # -------- the demonstration
    Case("demo-missing", _set("demo", lambda w: w.root / "dmeo"), "--demo {root}/dmeo: {root}/dmeo: no such folder"),
    Case("demo-identical-masks", lambda w: w.demo_json(lambda s: s["masks"].update(manipulator=s["masks"]["manipulandum"])),
         "demo.json, masks: the manipulator and manipulandum masks are identical"),
    Case("demo-frame-typo", lambda w: w.demo_json(lambda s: s["frames"][2].update(colour=s["frames"][2].pop("color"))),
         'unknown field "frames[2].colour" in "frames[2]"; did you mean "color"?'),
    Case("demo-depth-truncated", lambda w: _truncate(w.demo / "frames/000001_depth.png"),
         '000001_depth.png (field "frames[1].depth" of demo.json): the depth PNG cannot be decoded'),
    Case("demo-poses-truncated", lambda w: _truncate(w.demo / "poses_manipulator.npy", 0.9),
         'poses_manipulator.npy (field "poses.manipulator" of demo.json): cannot read the poses .npy'),
    # -------- flags (the part-matcher cases also show that every input above passed when left alone)
    Case("yaws-zero", lambda w: w.extra.extend(["--yaws", "0"]), "--yaws must be an integer >= 1"),
    Case("reestimate-negative", lambda w: w.extra.extend(["--reestimate", "-1"]), "--reestimate must be >= 0, got -1"),
    Case("d-thres-zero", lambda w: w.extra.extend(["--d-thres", "0"]), "--d-thres must be a positive distance"),
    Case("d-thres-nan", lambda w: w.extra.extend(["--d-thres", "nan"]), "--d-thres must be a positive distance"),
    Case("roi-estimator-typo", lambda w: w.extra.extend(["--roi-estimator", "closest_contcat"]),
         "--roi-estimator closest_contcat: unknown RoI estimator 'closest_contcat'"),
    Case("tracker-typo", lambda w: w.extra.extend(["--tracker", "ground_trth"]), "Did you mean: ground_truth?"),
    Case("part-matcher-typo", lambda w: w.extra.extend(["--part-matcher", "nearest_neighbour"]),
         "--part-matcher nearest_neighbour: unknown part matcher 'nearest_neighbour'"),
    Case("inputs-without-meta-are-valid", _without_meta, "--part-matcher no_such_matcher: unknown"),
    Case("novel-roi-matcher-on-a-whole-object-model", _whole_objects_model, "trained on the whole objects"),
]


def _features_without_backbone(ckpt: dict) -> None:
    from semcorr.model.module import CrossPoseModule

    torch.manual_seed(0)
    module = CrossPoseModule(model_kwargs={"emb_dim": 16, "ff_dim": 16}, feature_dim=8)
    ckpt["state_dict"] = module.state_dict()
    ckpt["hyper_parameters"] = dict(module.hparams)


@pytest.mark.parametrize("case", CASES, ids=[c.name for c in CASES])
def test_predict_refuses_bad_input_in_one_line(pristine, tmp_path, capsys, case):
    root = tmp_path / "w"
    shutil.copytree(pristine, root)
    w = Work(root, root / "model.ckpt", root / "demo", [root / "scene"], root / "out")
    case.setup(w)
    before = sorted(p.relative_to(root) for p in root.rglob("*"))
    rc = main(w.argv())
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert rc == case.code, err
    assert len(lines) == 1 and lines[0].startswith("semcorr predict: "), err
    assert "Traceback" not in err and "internal error" not in err
    assert case.message.format(root=root) in lines[0]
    assert sorted(p.relative_to(root) for p in root.rglob("*")) == before, "something was written"


def test_case_names_are_unique():
    assert len(CASES) == len({c.name for c in CASES})


def test_debug_shows_the_traceback(pristine, tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("SEMCORR_DEBUG", "0")  # restored afterwards: --debug sets it for child processes
    rc = main(["predict", "--debug", "--ckpt", str(tmp_path / "none.ckpt"), "--demo", str(pristine / "demo"),
               "--scene", str(pristine / "scene")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" in err and "CheckpointError" in err


def test_a_bad_scene_is_refused_before_the_checkpoint_is_read(pristine, tmp_path, capsys):
    """Order of the checks: the scenes (cheap) come before the checkpoint and the backbone (slow)."""
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"PK\x03\x04" + b"\x00" * 64)  # not loadable, but only the full load finds out
    rc = main(["predict", "--ckpt", str(junk), "--demo", str(pristine / "demo"), "--scene", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and f"--scene {tmp_path / 'x'}" in err and "junk.ckpt" not in err


# ------------------------------------------------------------------------------------------ properties
def _ok_or_clean(load: Callable[[], object], cls: type = SemcorrError) -> object | None:
    """``load()``, or None when it raised ``cls``; any other exception fails the test."""
    try:
        return load()
    except cls as exc:
        assert str(exc) and "\n" not in str(exc).strip()
        return None


@PROPERTY
@given(data=st.binary(max_size=4096))
def test_random_bytes_as_a_checkpoint(data):
    from semcorr.model.checkpoint import load_module

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.ckpt"
        path.write_bytes(data)
        with pytest.raises(CheckpointError, match="model.ckpt"):
            load_module(path)


@PROPERTY
@given(cut=st.floats(0.0, 1.0, exclude_max=True), flips=st.lists(st.tuples(st.floats(0, 1, exclude_max=True),
                                                                             st.integers(1, 255)), max_size=4))
def test_damaged_checkpoints(pristine, cut, flips):
    """A valid checkpoint cut anywhere, or with bytes changed: a CheckpointError or a usable module."""
    from semcorr.model.checkpoint import load_module

    data = bytearray((pristine / "model.ckpt").read_bytes())
    for where, xor in flips:
        data[int(where * len(data))] ^= xor
    if cut > 0.0:
        data = data[: int(cut * len(data))]
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "model.ckpt"
        path.write_bytes(bytes(data))
        module = _ok_or_clean(lambda: load_module(path), CheckpointError)
        if cut > 0.0:
            assert module is None  # a cut zip archive never loads
        elif module is not None:
            assert isinstance(module, torch.nn.Module)


def _png(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@PROPERTY
@given(target=st.sampled_from(["color.png", "depth.png", "mask_manipulator.png", "scene.json"]),
       kind=st.sampled_from(["random", "png-header", "cut"]), data=st.binary(max_size=2048),
       cut=st.floats(0.0, 1.0, exclude_max=True))
def test_random_bytes_as_a_scene_file(pristine, target, kind, data, cut):
    """Random bytes, a PNG signature with random bytes after it, or a valid file cut short, as any file
    of a scene: a DataFormatError that names the file (and the field), or a valid scene."""
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene"
        shutil.copytree(pristine / "scene", scene)
        original = (scene / target).read_bytes()
        content = {"random": data, "png-header": PNG_SIGNATURE + data,
                   "cut": original[: int(cut * len(original))]}[kind]
        (scene / target).write_bytes(content)
        try:
            load_scene(scene)
        except DataFormatError as exc:
            assert target in str(exc)
            if target != "scene.json":
                assert 'field "' in str(exc)


JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
                    max_leaves=8)
SCENE_PATHS = ["", "intrinsics", "depth", "masks"]


@PROPERTY
@given(where=st.sampled_from(SCENE_PATHS), key=st.text(min_size=1, max_size=12), value=JSON)
def test_unknown_keys_anywhere_in_scene_json_are_refused(pristine, where, key, value):
    from semcorr.perception.io import INTRINSICS_FIELDS, SCENE_FIELDS

    known = {"": SCENE_FIELDS, "intrinsics": INTRINSICS_FIELDS, "depth": ("encoding", "scale"),
             "masks": ("manipulator", "manipulandum")}[where]
    if key in known:
        return
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene"
        shutil.copytree(pristine / "scene", scene)
        _edit_json(scene / "scene.json", lambda s: (s[where] if where else s).__setitem__(key, value))
        with pytest.raises(DataFormatError, match="unknown field") as exc:
            load_scene(scene)
        assert "scene.json" in str(exc.value)


@PROPERTY
@given(field_path=st.sampled_from(["format", "intrinsics", "intrinsics.fx", "intrinsics.width", "intrinsics.cy",
                                   "depth", "depth.encoding", "depth.scale", "color", "depth_file", "masks",
                                   "masks.manipulator", "meta"]), value=JSON)
def test_any_json_value_in_any_scene_field(pristine, field_path, value):
    """Whatever JSON value stands in a field: a DataFormatError naming scene.json or the file, or a valid
    load."""
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene"
        shutil.copytree(pristine / "scene", scene)

        def edit(spec: dict) -> None:
            *parents, last = field_path.split(".")
            obj = spec
            for p in parents:
                obj = obj[p]
            obj[last] = value

        _edit_json(scene / "scene.json", edit)
        _ok_or_clean(lambda: load_scene(scene), DataFormatError)


DEPTH = hnp.arrays(np.float32, (H, W), elements=st.sampled_from(
    [np.float32(v) for v in (0.0, 0.8, 1.0, 1.2, -0.01, -3.0, float("nan"), float("inf"), float("-inf"), 5e4)]))


@PROPERTY
@given(depth=DEPTH)
def test_random_depth_arrays(pristine, depth):
    """npy depth with negative, NaN, inf or absurd values: negatives are refused with their count, the
    rest loads (NaN/inf as invalid) or is refused with a DataFormatError naming the file."""
    with tempfile.TemporaryDirectory() as tmp:
        scene_dir = Path(tmp) / "scene"
        scene = load_scene(pristine / "scene")
        save_scene(scene, scene_dir, depth_encoding="npy_float32")
        np.save(scene_dir / "depth.npy", depth)
        negative = int((np.isfinite(depth) & (depth < 0)).sum())
        try:
            back = load_scene(scene_dir)
        except DataFormatError as exc:
            assert "depth.npy" in str(exc) or "does not overlap any valid depth" in str(exc)  # names the file
            if negative:
                assert f"{negative} of {depth.size} depth pixels are negative" in str(exc)
            return
        assert negative == 0 and np.isfinite(back.frame.depth).all() and (back.frame.depth >= 0).all()


@PROPERTY
@given(depth=DEPTH)
def test_random_depth_arrays_in_memory(depth):
    """The writer refuses what the reader would refuse, before writing anything."""
    a, b = _masks()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "scene"
        scene = Scene(RGBDFrame(np.zeros((H, W, 3), np.uint8), depth), INTR, None, None, "s")
        if _ok_or_clean(lambda: save_scene(scene, out, depth_encoding="npy_float32"), DataFormatError) is None:
            assert not out.exists()
        else:
            load_scene(out)


@settings(max_examples=10, deadline=None, derandomize=True, database=None)
@given(data=st.binary(max_size=512))
def test_random_bytes_as_the_checkpoint_of_predict(pristine, data):
    """The same through the command line: exit 2, one line naming the checkpoint."""
    import contextlib

    with tempfile.TemporaryDirectory() as tmp:
        ckpt = Path(tmp) / "model.ckpt"
        ckpt.write_bytes(data)
        err = io.StringIO()
        with contextlib.redirect_stderr(err):
            rc = main(["predict", "--ckpt", str(ckpt), "--demo", str(pristine / "demo"),
                       "--scene", str(pristine / "scene"), "--out", str(Path(tmp) / "out")])
        assert rc == 2 and len(err.getvalue().strip().splitlines()) == 1 and "model.ckpt" in err.getvalue()
        assert not (Path(tmp) / "out").exists()
