import json
import shutil

import cv2
import numpy as np
import pytest
from PIL import Image

from semcorr.perception.io import (
    DataFormatError,
    load_demonstration,
    load_scene,
    save_demonstration,
    save_scene,
)
from semcorr.types import Demonstration, Intrinsics, RGBDFrame, Scene

H, W = 48, 64
INTR = Intrinsics(fx=60.0, fy=60.0, cx=31.5, cy=23.5, width=W, height=H)


def _pose(tx: float) -> np.ndarray:
    T = np.eye(4)
    c, s = np.cos(0.1 * tx), np.sin(0.1 * tx)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [tx, 0.0, 0.8]
    return T


def make_demo(n: int = 3) -> Demonstration:
    rng = np.random.default_rng(0)
    frames = []
    for t in range(n):
        depth = np.full((H, W), 1.0, np.float32) + rng.normal(0, 0.002, (H, W)).astype(np.float32)
        depth[10:20, 5 + t : 15 + t] = 0.7
        depth[25:40, 40:55] = 0.8
        depth[0, :3] = 0.0
        color = rng.integers(0, 255, (H, W, 3), dtype=np.uint8)
        frames.append(RGBDFrame(color, depth))
    mask_a = np.zeros((H, W), bool)
    mask_a[10:20, 5:15] = True
    mask_b = np.zeros((H, W), bool)
    mask_b[25:40, 40:55] = True
    poses = np.stack([_pose(0.01 * t) for t in range(n)])
    return Demonstration(frames, INTR, mask_a, mask_b, poses, np.repeat(np.eye(4)[None], n, 0), "d", {"task": "pour"})


@pytest.fixture
def demo_dir(tmp_path):
    return save_demonstration(make_demo(), tmp_path / "demo")


def _spec(path):
    return json.loads((path / "demo.json").read_text())


def _write_spec(path, spec):
    (path / "demo.json").write_text(json.dumps(spec))


@pytest.mark.parametrize("encoding,atol", [("png_uint16", 0.0005 + 1e-6), ("npy_float32", 0.0)])
def test_demo_round_trip(tmp_path, encoding, atol):
    demo = make_demo()
    out = save_demonstration(demo, tmp_path / "demo", depth_encoding=encoding)
    spec = _spec(out)
    assert spec["format"] == "semcorr.demo/1" and spec["depth"]["encoding"] == encoding
    assert spec["frames"][0]["color"] == "frames/000000_color.png"
    back = load_demonstration(out)
    assert back.name == "demo" and back.meta == {"task": "pour"} and back.intrinsics == INTR
    assert len(back.frames) == 3
    for f, g in zip(demo.frames, back.frames):
        np.testing.assert_array_equal(f.color, g.color)
        assert g.depth.dtype == np.float32
        np.testing.assert_allclose(g.depth, f.depth, atol=atol)
    np.testing.assert_array_equal(back.mask_a, demo.mask_a)
    np.testing.assert_array_equal(back.mask_b, demo.mask_b)
    np.testing.assert_allclose(back.poses_a, demo.poses_a)
    # colour stays RGB (not BGR) on disk
    assert (np.asarray(Image.open(out / "frames/000000_color.png")) == demo.frames[0].color).all()
    # no temp folders left behind; existing target refused unless overwrite
    assert [p.name for p in tmp_path.iterdir()] == ["demo"]
    with pytest.raises(FileExistsError, match="overwrite=True"):
        save_demonstration(demo, out)
    save_demonstration(demo, out, overwrite=True)
    assert [p.name for p in tmp_path.iterdir()] == ["demo"]


def test_demo_without_poses(tmp_path):
    demo = make_demo()
    demo.poses_a = demo.poses_b = None
    back = load_demonstration(save_demonstration(demo, tmp_path / "d"))
    assert back.poses_a is None and back.poses_b is None and "poses" not in _spec(tmp_path / "d")


def test_scene_round_trip(tmp_path):
    demo = make_demo(1)
    scene = Scene(demo.frames[0], INTR, demo.mask_a, None, "s", {"k": 1})
    back = load_scene(save_scene(scene, tmp_path / "scene"))
    np.testing.assert_array_equal(back.frame.color, scene.frame.color)
    np.testing.assert_allclose(back.frame.depth, scene.frame.depth, atol=0.0006)
    np.testing.assert_array_equal(back.mask_a, scene.mask_a)
    assert back.mask_b is None and back.meta == {"k": 1}
    scene2 = Scene(demo.frames[0], INTR)
    back2 = load_scene(save_scene(scene2, tmp_path / "s2", depth_encoding="npy_float32"))
    assert back2.mask_a is None and back2.mask_b is None
    np.testing.assert_array_equal(back2.frame.depth, scene2.frame.depth)


def _set(path, key, value):
    spec = _spec(path)
    cur = spec
    *parents, last = key.split(".")
    for p in parents:
        cur = cur[p]
    if value is KeyError:
        del cur[last]
    else:
        cur[last] = value
    _write_spec(path, spec)


@pytest.mark.parametrize(
    "key,value,match",
    [
        ("format", "semcorr.demo/2", "unknown \"format\""),
        ("intrinsics", KeyError, "\"intrinsics\" is missing"),
        ("intrinsics.fx", -5.0, "positive focal"),
        ("intrinsics.fy", 0, "positive focal"),
        ("intrinsics.cx", 100.0, "outside the image"),
        ("intrinsics.cy", -1.0, "outside the image"),
        ("intrinsics.width", 32, "intrinsics say 32x48"),
        ("intrinsics.height", 0, "positive integer"),
        ("depth.encoding", "png8", "must be one of"),
        ("depth.scale", 1.0, "median depth .* implausible"),
        ("depth.scale", 0.00001, "median depth .* implausible"),
        ("depth.encoding", "npy_float32", "not a .npy"),
        ("frames", [], "non-empty list"),
        ("masks", {"manipulator": "masks/manipulator.png"}, "\"masks\" must give"),
    ],
)
def test_bad_spec_fields(demo_dir, key, value, match):
    _set(demo_dir, key, value)
    with pytest.raises(DataFormatError, match=match) as exc:
        load_demonstration(demo_dir)
    assert any(s in str(exc.value) for s in ("demo.json", ".png", ".npy"))  # names the file


def test_bad_files(demo_dir):
    d = demo_dir
    # 8-bit depth PNG
    orig = (d / "frames/000001_depth.png").read_bytes()
    cv2.imwrite(str(d / "frames/000001_depth.png"), np.full((H, W), 100, np.uint8))
    with pytest.raises(DataFormatError, match=r"000001_depth.png \(field \"frames\[1\].depth\" of demo.json\): depth PNG is uint8 \(8-bit\)"):
        load_demonstration(d)
    # 3-channel depth PNG
    cv2.imwrite(str(d / "frames/000001_depth.png"), np.full((H, W, 3), 100, np.uint16))
    with pytest.raises(DataFormatError, match="3 channels"):
        load_demonstration(d)
    # all-invalid depth
    cv2.imwrite(str(d / "frames/000001_depth.png"), np.zeros((H, W), np.uint16))
    with pytest.raises(DataFormatError, match=r"000001_depth.png \(field .*\): depth is invalid everywhere"):
        load_demonstration(d)
    # size mismatch
    cv2.imwrite(str(d / "frames/000001_depth.png"), np.full((H, W + 2), 900, np.uint16))
    with pytest.raises(DataFormatError, match=r"000001_depth.png \(field .*\): depth image is 66x48 .* intrinsics say 64x48"):
        load_demonstration(d)
    (d / "frames/000001_depth.png").write_bytes(orig)
    load_demonstration(d)  # restored: valid again
    Image.fromarray(np.zeros((H + 1, W, 3), np.uint8)).save(d / "frames/000002_color.png")
    with pytest.raises(DataFormatError, match=r"000002_color.png \(field \"frames\[2\].color\" of demo.json\): colour image is 64x49"):
        load_demonstration(d)
    Image.fromarray(np.zeros((H, W), np.uint8)).save(d / "frames/000002_color.png")
    with pytest.raises(DataFormatError, match=r"000002_color.png \(field .*\): colour image mode is 'L'"):
        load_demonstration(d)
    (d / "frames/000002_color.png").unlink()
    with pytest.raises(DataFormatError, match=r"frames\[2\].color.* does not exist"):
        load_demonstration(d)


def test_float_depth_in_wrong_container(tmp_path):
    d = save_demonstration(make_demo(), tmp_path / "d", depth_encoding="npy_float32")
    np.save(d / "frames/000000_depth.npy", np.full((H, W), 800, np.uint16))
    with pytest.raises(DataFormatError, match="npy_float32 depth must be float32 metres, got uint16"):
        load_demonstration(d)
    np.save(d / "frames/000000_depth.npy", np.full((H, W), 800.0, np.float32))  # millimetres, not metres
    with pytest.raises(DataFormatError, match="median depth 800 m is implausible"):
        load_demonstration(d)


@pytest.mark.parametrize(
    "which,array,match",
    [
        ("manipulator", np.zeros((H, W), np.uint8), "mask is empty"),
        ("manipulator", np.full((H, W), 255, np.uint8), "covers the whole image"),
        ("manipulandum", np.zeros((H, W - 1), np.uint8), "mask is 63x48"),
        ("manipulandum", np.zeros((H, W, 3), np.uint8), "mode is 'RGB'"),
    ],
)
def test_bad_masks(demo_dir, which, array, match):
    Image.fromarray(array).save(demo_dir / f"masks/{which}.png")
    with pytest.raises(DataFormatError, match=match) as exc:
        load_demonstration(demo_dir)
    assert f"{which}.png" in str(exc.value)


def test_mask_not_on_valid_depth(demo_dir):
    m = np.zeros((H, W), np.uint8)
    m[0, :3] = 255  # exactly the invalid-depth pixels of frame 0
    Image.fromarray(m).save(demo_dir / "masks/manipulator.png")
    with pytest.raises(DataFormatError, match="does not overlap any valid depth"):
        load_demonstration(demo_dir)


@pytest.mark.parametrize(
    "array,match",
    [
        (np.repeat(np.eye(4)[None], 2, 0), "T=2 transforms but there are 3 frames"),
        (np.zeros((3, 3, 4)), r"\(T, 4, 4\)"),
        (np.repeat((np.eye(4) * 2)[None], 3, 0), "pose 0 is not rigid"),
        (np.repeat(np.diag([1.0, 1.0, -1.0, 1.0])[None], 3, 0), "det R = -1"),
        (np.full((3, 4, 4), np.nan), "NaN"),
    ],
)
def test_bad_poses(demo_dir, array, match):
    np.save(demo_dir / "poses_manipulator.npy", array)
    with pytest.raises(DataFormatError, match=match) as exc:
        load_demonstration(demo_dir)
    assert "poses_manipulator.npy" in str(exc.value)


def test_writer_validates_before_writing(tmp_path):
    demo = make_demo()
    demo.mask_b = np.zeros((H, W), bool)
    with pytest.raises(DataFormatError, match="mask_b: mask is empty"):
        save_demonstration(demo, tmp_path / "bad")
    assert not any(tmp_path.iterdir())
    demo = make_demo()
    demo.frames[1].depth = demo.frames[1].depth * 1000  # millimetres by mistake
    with pytest.raises(DataFormatError, match=r"frames\[1\].depth: median depth"):
        save_demonstration(demo, tmp_path / "bad")


def test_missing_demo_json(tmp_path):
    with pytest.raises(DataFormatError, match="demo.json: file not found"):
        load_demonstration(tmp_path)
    shutil.rmtree(tmp_path)


def _scene_dir(tmp_path, encoding="png_uint16", **kw):
    demo = make_demo(1)
    scene = Scene(demo.frames[0], INTR, demo.mask_a, demo.mask_b, "s", {"k": 1})
    return save_scene(scene, tmp_path / "scene", depth_encoding=encoding, **kw)


def _edit(path, name, edit):
    spec = json.loads((path / name).read_text())
    edit(spec)
    (path / name).write_text(json.dumps(spec))


def test_meta_is_optional_everywhere(tmp_path, demo_dir):
    _edit(demo_dir, "demo.json", lambda s: s.pop("meta"))
    assert load_demonstration(demo_dir).meta == {}
    _edit(demo_dir, "demo.json", lambda s: s.update(meta=None))
    assert load_demonstration(demo_dir).meta == {}
    scene_dir = _scene_dir(tmp_path)
    _edit(scene_dir, "scene.json", lambda s: s.pop("meta"))
    scene = load_scene(scene_dir)
    assert scene.meta == {}
    scene.meta = None  # an in-memory scene or demo without meta is written with an empty one
    back = load_scene(save_scene(scene, tmp_path / "again"))
    assert back.meta == {} and json.loads((tmp_path / "again" / "scene.json").read_text())["meta"] == {}
    demo = make_demo()
    demo.meta = None
    assert load_demonstration(save_demonstration(demo, tmp_path / "d2")).meta == {}


@pytest.mark.parametrize(
    "name,edit,message",
    [
        ("scene.json", lambda s: s.update(mask=s.pop("masks")), 'unknown field "mask" in the top level; did you mean "masks"?'),
        ("scene.json", lambda s: s.update(colour="color.png"), 'unknown field "colour"'),
        ("scene.json", lambda s: s["masks"].update(manipulater="mask_manipulator.png"),
         'unknown field "masks.manipulater" in "masks"; did you mean "manipulator"?'),
        ("scene.json", lambda s: s["intrinsics"].update(fxx=1.0), 'unknown field "intrinsics.fxx"'),
        ("scene.json", lambda s: s["depth"].update(scael=0.001), 'did you mean "scale"?'),
        ("demo.json", lambda s: s.update(frame=s["frames"]), 'unknown field "frame" in the top level; did you mean "frames"?'),
        ("demo.json", lambda s: s["frames"][1].update(colour="x.png"),
         'unknown field "frames[1].colour" in "frames[1]"; did you mean "color"?'),
        ("demo.json", lambda s: s["poses"].update(manipulandun="poses_manipulandum.npy"), 'did you mean "manipulandum"?'),
        ("demo.json", lambda s: s.update(notes="free text"), 'Free-form information belongs in "meta"'),
    ],
)
def test_unknown_fields_are_refused_with_the_closest_name(tmp_path, demo_dir, name, edit, message):
    path = _scene_dir(tmp_path) if name == "scene.json" else demo_dir
    load = load_scene if name == "scene.json" else load_demonstration
    load(path)  # valid before the edit
    _edit(path, name, edit)
    with pytest.raises(DataFormatError) as exc:
        load(path)
    assert message in str(exc.value) and name in str(exc.value)


def test_meta_may_hold_anything(demo_dir):
    _edit(demo_dir, "demo.json", lambda s: s.update(meta={"mask": 1, "frames": [], "nested": {"x": [1, None]}}))
    assert load_demonstration(demo_dir).meta["mask"] == 1


def test_negative_depth_is_refused_with_the_file_and_the_count(tmp_path):
    scene_dir = _scene_dir(tmp_path, "npy_float32")
    depth = np.load(scene_dir / "depth.npy")
    depth[:2, :5] = -0.25  # 10 negative pixels
    np.save(scene_dir / "depth.npy", depth)
    with pytest.raises(DataFormatError) as exc:
        load_scene(scene_dir)
    msg = str(exc.value)
    assert "depth.npy" in msg and 'field "depth_file"' in msg and "10 of 3072 depth pixels are negative" in msg
    assert "min -0.25 m" in msg
    depth[:2, :5] = np.nan  # NaN and inf are invalid pixels, not errors
    depth[2, :3] = np.inf
    np.save(scene_dir / "depth.npy", depth)
    back = load_scene(scene_dir).frame.depth
    assert (back[:2, :5] == 0).all() and (back[2, :3] == 0).all() and (back[2, 3:] > 0).all()
    # the writer refuses it too
    demo = make_demo(1)
    demo.frames[0].depth[0, 0] = -1.0
    with pytest.raises(DataFormatError, match=r"frames\[0\].depth: 1 of 3072 depth pixels are negative"):
        save_demonstration(demo, tmp_path / "neg")
    assert not (tmp_path / "neg").exists()


def test_identical_or_overlapping_masks_are_refused(tmp_path, demo_dir):
    _edit(demo_dir, "demo.json", lambda s: s["masks"].update(manipulandum="masks/manipulator.png"))
    with pytest.raises(DataFormatError, match="demo.json, masks: the manipulator and manipulandum masks are identical"):
        load_demonstration(demo_dir)
    scene_dir = _scene_dir(tmp_path)
    m = np.zeros((H, W), np.uint8)
    m[10:20, 5:16] = 255  # the manipulator's mask and one more column: IoU 10/11
    Image.fromarray(m).save(scene_dir / "mask_manipulandum.png")
    with pytest.raises(DataFormatError, match=r"scene.json, masks: .* overlap on 100 pixels \(IoU 0.91\)"):
        load_scene(scene_dir)
    m[:] = 0
    m[19:30, 14:40] = 255  # touching the manipulator's corner: fine
    Image.fromarray(m).save(scene_dir / "mask_manipulandum.png")
    load_scene(scene_dir)
    demo = make_demo()
    demo.mask_b = demo.mask_a.copy()
    with pytest.raises(DataFormatError, match="masks are identical"):
        save_demonstration(demo, tmp_path / "same")
    assert not (tmp_path / "same").exists()


@pytest.mark.parametrize(
    "rel,field,damage,message",
    [
        ("frames/000001_color.png", "frames[1].color", "truncate", "the colour image cannot be decoded"),
        ("frames/000001_color.png", "frames[1].color", "text", "not an image file"),
        ("frames/000002_depth.png", "frames[2].depth", "truncate", "the depth PNG cannot be decoded"),
        ("frames/000002_depth.png", "frames[2].depth", "text", "the depth PNG cannot be decoded"),
        ("masks/manipulandum.png", "masks.manipulandum", "truncate", "the mask cannot be decoded"),
        ("masks/manipulator.png", "masks.manipulator", "empty", "not an image file (0 bytes"),
        ("poses_manipulator.npy", "poses.manipulator", "truncate", "cannot read the poses .npy"),
    ],
)
def test_damaged_files_name_the_file_and_the_field(demo_dir, rel, field, damage, message):
    path = demo_dir / rel
    data = path.read_bytes()
    path.write_bytes({"truncate": data[: len(data) * 2 // 3], "text": b"not an image\n", "empty": b""}[damage])
    with pytest.raises(DataFormatError) as exc:
        load_demonstration(demo_dir)
    assert str(exc.value).startswith(f'{path} (field "{field}" of demo.json): ')
    assert message in str(exc.value)


def test_json_that_is_not_text_or_a_folder_that_is_not_there(tmp_path, demo_dir):
    (demo_dir / "demo.json").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(DataFormatError, match=r"demo.json: not UTF-8 text \(byte 0\)"):
        load_demonstration(demo_dir)
    with pytest.raises(DataFormatError, match="no_such_scene: no such folder"):
        load_scene(tmp_path / "no_such_scene")
    (tmp_path / "a_file").write_text("x")
    with pytest.raises(DataFormatError, match="a_file: not a folder"):
        load_scene(tmp_path / "a_file")
