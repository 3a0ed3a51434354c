"""On-disk format of demonstrations (``semcorr.demo/1``) and novel scenes (``semcorr.scene/1``).

The format is documented for people writing it by hand in ``docs/data-format.md``. The loaders validate
everything and raise :class:`DataFormatError` (a ``ValueError``) naming the file, the field and the fix.
The writers validate the in-memory data the same way and write atomically (a temporary folder, then a
rename), so a reader never sees half a demonstration.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from semcorr.types import Demonstration, Intrinsics, RGBDFrame, Scene

DEMO_FORMAT = "semcorr.demo/1"
SCENE_FORMAT = "semcorr.scene/1"
DEPTH_ENCODINGS = ("png_uint16", "npy_float32")
#: plausible range of the median valid depth, metres
MEDIAN_DEPTH_RANGE = (0.01, 20.0)
#: tolerance on ``R^T R = I`` for poses
ROTATION_TOL = 1e-4


class DataFormatError(ValueError):
    """A demonstration or scene on disk (or in memory, before writing) breaks the format."""


# ----------------------------------------------------------------------------------------- validation
def _fail(where: str, msg: str) -> DataFormatError:
    return DataFormatError(f"{where}: {msg}")


def parse_intrinsics(d: Any, where: str) -> Intrinsics:
    """Validated :class:`Intrinsics` from the ``"intrinsics"`` JSON object (``where`` names the file)."""
    if not isinstance(d, dict):
        raise _fail(where, 'field "intrinsics" is missing or not an object; give {"fx", "fy", "cx", "cy", '
                    '"width", "height"} in pixels')
    missing = [k for k in ("fx", "fy", "cx", "cy", "width", "height") if k not in d]
    if missing:
        raise _fail(where, f'"intrinsics" lacks {", ".join(missing)} (pixels; width/height of the images)')
    for k in ("width", "height"):
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v != int(v) or int(v) <= 0:
            raise _fail(where, f'"intrinsics.{k}" must be a positive integer number of pixels, got {v!r}')
    w, h = int(d["width"]), int(d["height"])
    vals = {}
    for k in ("fx", "fy", "cx", "cy"):
        v = d[k]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise _fail(where, f'"intrinsics.{k}" must be a finite number of pixels, got {v!r}')
        vals[k] = float(v)
    for k in ("fx", "fy"):
        if vals[k] <= 0:
            raise _fail(where, f'"intrinsics.{k}" = {vals[k]} must be a positive focal length in pixels')
        if vals[k] > 100 * max(w, h):
            raise _fail(where, f'"intrinsics.{k}" = {vals[k]} px is absurd for a {w}x{h} image (field of '
                        "view < 0.6 degrees); is it in pixels?")
    if not (0.0 <= vals["cx"] <= w):
        raise _fail(where, f'"intrinsics.cx" = {vals["cx"]} lies outside the image [0, width={w}]')
    if not (0.0 <= vals["cy"] <= h):
        raise _fail(where, f'"intrinsics.cy" = {vals["cy"]} lies outside the image [0, height={h}]')
    return Intrinsics(vals["fx"], vals["fy"], vals["cx"], vals["cy"], w, h)


def check_intrinsics(intr: Intrinsics, where: str) -> Intrinsics:
    """Validate an in-memory :class:`Intrinsics`."""
    return parse_intrinsics(
        {"fx": intr.fx, "fy": intr.fy, "cx": intr.cx, "cy": intr.cy, "width": intr.width, "height": intr.height},
        where,
    )


def parse_depth_spec(d: Any, where: str) -> tuple[str, float]:
    """(encoding, scale) from the ``"depth"`` JSON object."""
    if not isinstance(d, dict):
        raise _fail(where, 'field "depth" is missing or not an object; give {"encoding": "png_uint16", '
                    '"scale": 0.001} or {"encoding": "npy_float32"}')
    enc = d.get("encoding")
    if enc not in DEPTH_ENCODINGS:
        raise _fail(where, f'"depth.encoding" = {enc!r}; must be one of {", ".join(DEPTH_ENCODINGS)}')
    scale = d.get("scale", 0.001 if enc == "png_uint16" else 1.0)
    if isinstance(scale, bool) or not isinstance(scale, (int, float)) or not math.isfinite(scale) or scale <= 0:
        raise _fail(where, f'"depth.scale" must be a positive number (metres per PNG unit, 0.001 for '
                    f"millimetres), got {scale!r}")
    return enc, float(scale)


def check_depth(depth: np.ndarray, where: str, scale_hint: str = "") -> None:
    """Depth (H, W) metres: not all invalid, median of valid values plausible."""
    valid = np.isfinite(depth) & (depth > 0)
    if not valid.any():
        raise _fail(where, "depth is invalid everywhere (all 0 or NaN)")
    med = float(np.median(depth[valid]))
    lo, hi = MEDIAN_DEPTH_RANGE
    if not (lo <= med <= hi):
        raise _fail(where, f"median depth {med:.4g} m is implausible (expected {lo}..{hi} m). {scale_hint}".strip())


def check_mask(mask: np.ndarray, shape: tuple[int, int], where: str, depth: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool mask: right size, neither empty nor everything, overlapping valid depth."""
    mask = np.asarray(mask)
    if mask.ndim != 2:
        raise _fail(where, f"mask must be a single-channel (H, W) image, got shape {mask.shape}")
    if mask.shape != tuple(shape):
        raise _fail(where, f"mask is {mask.shape[1]}x{mask.shape[0]} (WxH) but the images are "
                    f"{shape[1]}x{shape[0]}")
    mask = mask.astype(bool)
    if not mask.any():
        raise _fail(where, "mask is empty (no nonzero pixel); nonzero marks the object")
    if mask.all():
        raise _fail(where, "mask covers the whole image; it must mark only the object (nonzero = object)")
    if depth is not None:
        if not (mask & np.isfinite(depth) & (depth > 0)).any():
            raise _fail(where, "mask does not overlap any valid depth pixel of the first frame (is it the "
                        "right mask / frame, or flipped?)")
    return mask


def check_poses(poses: Any, n_frames: int, where: str) -> np.ndarray:
    """(T, 4, 4) float64 rigid transforms, T == ``n_frames``."""
    poses = np.asarray(poses)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4):
        raise _fail(where, f"poses must be a (T, 4, 4) array of T_camera_from_object, got shape {poses.shape}")
    if poses.shape[0] != n_frames:
        raise _fail(where, f"poses has T={poses.shape[0]} transforms but there are {n_frames} frames; "
                    "give one pose per frame")
    if not np.issubdtype(poses.dtype, np.floating):
        raise _fail(where, f"poses must be floating point (float64), got {poses.dtype}")
    poses = poses.astype(np.float64)
    if not np.isfinite(poses).all():
        raise _fail(where, "poses contain NaN or inf")
    bottom = np.abs(poses[:, 3, :] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    R = poses[:, :3, :3]
    orth = np.abs(np.einsum("tji,tjk->tik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.nonzero((bottom > 1e-6) | (orth > ROTATION_TOL) | (det <= 0))[0]
    if bad.size:
        t = int(bad[0])
        raise _fail(where, f"pose {t} is not rigid (last row {poses[t, 3].tolist()}, max |R^T R - I| = "
                    f"{orth[t]:.2e}, det R = {det[t]:.4f}); poses must be rotation + translation, metres "
                    f"({bad.size} bad poses)")
    return poses


def check_color(color: np.ndarray, shape: tuple[int, int], where: str) -> np.ndarray:
    color = np.asarray(color)
    if color.ndim != 3 or color.shape[2] != 3:
        raise _fail(where, f"colour must be (H, W, 3) RGB, got shape {color.shape}")
    if color.dtype != np.uint8:
        raise _fail(where, f"colour must be 8-bit (uint8), got {color.dtype}")
    if color.shape[:2] != tuple(shape):
        raise _fail(where, f"colour image is {color.shape[1]}x{color.shape[0]} (WxH) but intrinsics say "
                    f"{shape[1]}x{shape[0]}")
    return color


def check_depth_array(depth: np.ndarray, shape: tuple[int, int], where: str) -> np.ndarray:
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise _fail(where, f"depth must be a single-channel (H, W) image, got shape {depth.shape}")
    if not np.issubdtype(depth.dtype, np.floating):
        raise _fail(where, f"in-memory depth must be float metres, got {depth.dtype}")
    if depth.shape != tuple(shape):
        raise _fail(where, f"depth image is {depth.shape[1]}x{depth.shape[0]} (WxH) but intrinsics say "
                    f"{shape[1]}x{shape[0]}")
    check_depth(depth, where)
    return depth.astype(np.float32)


# ----------------------------------------------------------------------------------------- file reading
def _resolve(root: Path, rel: Any, where: str, field: str) -> Path:
    if not isinstance(rel, str) or not rel:
        raise _fail(where, f'"{field}" must be a file path relative to {root}, got {rel!r}')
    path = (root / rel) if not os.path.isabs(rel) else Path(rel)
    if not path.is_file():
        raise _fail(where, f'"{field}" = {rel!r}: file {path} does not exist')
    return path


def read_color(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an 8-bit RGB PNG (or JPEG)."""
    from PIL import Image

    with Image.open(path) as im:
        if im.mode != "RGB":
            raise _fail(str(path), f"colour image mode is {im.mode!r}; it must be 8-bit RGB (convert it, e.g. "
                        "PIL Image.convert('RGB'))")
        color = np.asarray(im, dtype=np.uint8).copy()
    return check_color(color, shape, str(path))


def read_mask(path: Path, shape: tuple[int, int], depth: np.ndarray | None) -> np.ndarray:
    """(H, W) bool from an 8-bit single-channel PNG, nonzero = object."""
    from PIL import Image

    with Image.open(path) as im:
        if im.mode not in ("L", "1", "P"):
            raise _fail(str(path), f"mask image mode is {im.mode!r}; it must be an 8-bit single-channel PNG "
                        "(mode 'L'), nonzero = object")
        mask = np.asarray(im)
    return check_mask(mask, shape, str(path), depth)


def read_depth(path: Path, encoding: str, scale: float, shape: tuple[int, int], where: str) -> np.ndarray:
    """(H, W) float32 metres, 0 where invalid."""
    if encoding == "png_uint16":
        if path.suffix.lower() != ".png":
            raise _fail(where, f'depth file {path.name} is not a .png but "depth.encoding" is "png_uint16"; '
                        'use "npy_float32" for .npy files')
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise _fail(str(path), "cannot read depth PNG")
        if raw.ndim != 2:
            raise _fail(str(path), f"depth PNG has {raw.shape[2]} channels; it must be single-channel 16-bit "
                        "(uint16, metres = value * depth.scale)")
        if raw.dtype != np.uint16:
            raise _fail(str(path), f"depth PNG is {raw.dtype} ({raw.dtype.itemsize * 8}-bit); it must be 16-bit "
                        "(uint16, e.g. millimetres with depth.scale = 0.001). 8-bit depth loses precision")
        depth = raw.astype(np.float32) * np.float32(scale)
        hint = f'"depth.scale" = {scale} metres per unit; millimetre PNGs use 0.001.'
    else:
        if path.suffix.lower() != ".npy":
            raise _fail(where, f'depth file {path.name} is not a .npy but "depth.encoding" is "npy_float32"; '
                        'use "png_uint16" for 16-bit PNGs')
        try:
            raw = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise _fail(str(path), f"cannot read depth .npy: {exc}") from exc
        if raw.ndim != 2:
            raise _fail(str(path), f"depth array must be (H, W), got shape {raw.shape}")
        if not np.issubdtype(raw.dtype, np.floating):
            raise _fail(str(path), f"npy_float32 depth must be float32 metres, got {raw.dtype} (integer "
                        'depth belongs in a 16-bit PNG with "encoding": "png_uint16" and a "scale")')
        depth = np.where(np.isfinite(raw), raw, 0).astype(np.float32)
        hint = "npy_float32 depth must be in metres."
    if depth.shape != tuple(shape):
        raise _fail(str(path), f"depth image is {depth.shape[1]}x{depth.shape[0]} (WxH) but intrinsics say "
                    f"{shape[1]}x{shape[0]}")
    check_depth(depth, str(path), hint)
    return depth


def _read_json(path: Path, expected_format: str) -> dict:
    if not path.is_file():
        raise DataFormatError(f"{path}: file not found (a {expected_format} directory holds "
                              f"{path.name}; see docs/data-format.md)")
    try:
        spec = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{path}: not valid JSON: {exc}") from exc
    if not isinstance(spec, dict):
        raise DataFormatError(f"{path}: top level must be a JSON object")
    fmt = spec.get("format")
    if fmt != expected_format:
        raise DataFormatError(f'{path}: unknown "format" {fmt!r}; this semcorr reads {expected_format!r} '
                              "(see docs/data-format.md)")
    meta = spec.get("meta", {})
    if meta is None:
        spec["meta"] = {}
    elif not isinstance(meta, dict):
        raise DataFormatError(f'{path}: "meta" must be a JSON object, got {type(meta).__name__}')
    return spec


def _read_header(root: Path, filename: str, fmt: str) -> tuple[dict, str, Intrinsics, tuple[int, int], str, float]:
    """The JSON description of a demo/scene folder with its intrinsics, image shape and depth encoding."""
    where = str(root / filename)
    spec = _read_json(root / filename, fmt)
    intr = parse_intrinsics(spec.get("intrinsics"), where)
    enc, scale = parse_depth_spec(spec.get("depth"), where)
    return spec, where, intr, (intr.height, intr.width), enc, scale


# ----------------------------------------------------------------------------------------- demonstrations
def load_demonstration(path: str | os.PathLike) -> Demonstration:
    """Read and validate a ``semcorr.demo/1`` directory. ``name`` is the directory name."""
    root = Path(path)
    spec, where, intr, shape, enc, scale = _read_header(root, "demo.json", DEMO_FORMAT)
    frames_spec = spec.get("frames")
    if not isinstance(frames_spec, list) or not frames_spec:
        raise _fail(where, '"frames" must be a non-empty list of {"color": ..., "depth": ...}')
    frames = []
    for i, f in enumerate(frames_spec):
        if not isinstance(f, dict) or "color" not in f or "depth" not in f:
            raise _fail(where, f'"frames[{i}]" must be an object with "color" and "depth" file paths')
        color = read_color(_resolve(root, f["color"], where, f"frames[{i}].color"), shape)
        depth = read_depth(_resolve(root, f["depth"], where, f"frames[{i}].depth"), enc, scale, shape, where)
        frames.append(RGBDFrame(color, depth))
    masks = spec.get("masks")
    if not isinstance(masks, dict) or "manipulator" not in masks or "manipulandum" not in masks:
        raise _fail(where, '"masks" must give "manipulator" and "manipulandum" first-frame mask PNGs')
    mask_a = read_mask(_resolve(root, masks["manipulator"], where, "masks.manipulator"), shape, frames[0].depth)
    mask_b = read_mask(_resolve(root, masks["manipulandum"], where, "masks.manipulandum"), shape, frames[0].depth)
    poses = spec.get("poses") or {}
    if not isinstance(poses, dict):
        raise _fail(where, '"poses" must be an object {"manipulator": file.npy, "manipulandum": file.npy}')
    loaded = {}
    for key in ("manipulator", "manipulandum"):
        rel = poses.get(key)
        if rel is None:
            loaded[key] = None
            continue
        p = _resolve(root, rel, where, f"poses.{key}")
        try:
            arr = np.load(p, allow_pickle=False)
        except Exception as exc:
            raise _fail(str(p), f"cannot read poses .npy: {exc}") from exc
        loaded[key] = check_poses(arr, len(frames), str(p))
    return Demonstration(
        frames=frames, intrinsics=intr, mask_a=mask_a, mask_b=mask_b,
        poses_a=loaded["manipulator"], poses_b=loaded["manipulandum"], name=root.name, meta=spec["meta"],
    )


def validate_demonstration(demo: Demonstration) -> None:
    """Check an in-memory demonstration against the format rules (raises :class:`DataFormatError`)."""
    where = f"demonstration {demo.name!r}"
    intr = check_intrinsics(demo.intrinsics, where + " intrinsics")
    shape = (intr.height, intr.width)
    if not demo.frames:
        raise _fail(where, "has no frames")
    for i, f in enumerate(demo.frames):
        check_color(f.color, shape, f"{where} frames[{i}].color")
        check_depth_array(f.depth, shape, f"{where} frames[{i}].depth")
    check_mask(demo.mask_a, shape, f"{where} mask_a", demo.frames[0].depth)
    check_mask(demo.mask_b, shape, f"{where} mask_b", demo.frames[0].depth)
    for name in ("poses_a", "poses_b"):
        if getattr(demo, name) is not None:
            check_poses(getattr(demo, name), len(demo.frames), f"{where} {name}")
    _json_meta(demo.meta, where)


def _json_meta(meta: Any, where: str) -> str:
    if not isinstance(meta, dict):
        raise _fail(where, f"meta must be a dict, got {type(meta).__name__}")
    try:
        return json.dumps(meta)
    except (TypeError, ValueError) as exc:
        raise _fail(where, f"meta is not JSON-serialisable: {exc}") from exc


def _encode_depth(depth: np.ndarray, encoding: str, scale: float) -> tuple[bytes, str]:
    """(file bytes, suffix) of one depth image; invalid (0/NaN/inf or beyond the uint16 range) → 0."""
    if encoding == "npy_float32":
        import io

        buf = io.BytesIO()
        np.save(buf, np.where(np.isfinite(depth), depth, 0).astype(np.float32), allow_pickle=False)
        return buf.getvalue(), ".npy"
    import cv2

    units = np.where(np.isfinite(depth) & (depth > 0), np.round(depth / scale), 0)
    units = np.where(units > 65535, 0, units).astype(np.uint16)
    ok, buf = cv2.imencode(".png", units)
    if not ok:  # pragma: no cover
        raise RuntimeError("cv2 failed to encode a depth PNG")
    return buf.tobytes(), ".png"


def _png_bytes(array: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def _write_dir_atomically(path: Path, fill, overwrite: bool) -> Path:
    """Create ``path`` by filling a sibling temporary folder and renaming it into place."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        fill(tmp)
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path


def _intrinsics_json(intr: Intrinsics) -> dict:
    return {"fx": float(intr.fx), "fy": float(intr.fy), "cx": float(intr.cx), "cy": float(intr.cy),
            "width": int(intr.width), "height": int(intr.height)}


def save_demonstration(
    demo: Demonstration,
    path: str | os.PathLike,
    depth_encoding: str = "png_uint16",
    depth_scale: float = 0.001,
    overwrite: bool = False,
) -> Path:
    """Write ``demo`` as a ``semcorr.demo/1`` directory at ``path`` (validated first, written atomically).

    ``png_uint16`` stores ``round(depth / depth_scale)`` (millimetres by default; depth beyond
    ``65535 * depth_scale`` is stored as invalid); ``npy_float32`` stores metres exactly.
    """
    if depth_encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth_encoding must be one of {DEPTH_ENCODINGS}, got {depth_encoding!r}")
    validate_demonstration(demo)

    def fill(tmp: Path) -> None:
        (tmp / "frames").mkdir()
        (tmp / "masks").mkdir()
        frames = []
        for i, f in enumerate(demo.frames):
            data, suffix = _encode_depth(f.depth, depth_encoding, depth_scale)
            color_rel, depth_rel = f"frames/{i:06d}_color.png", f"frames/{i:06d}_depth{suffix}"
            (tmp / color_rel).write_bytes(_png_bytes(np.ascontiguousarray(f.color)))
            (tmp / depth_rel).write_bytes(data)
            frames.append({"color": color_rel, "depth": depth_rel})
        (tmp / "masks/manipulator.png").write_bytes(_png_bytes(demo.mask_a.astype(np.uint8) * 255))
        (tmp / "masks/manipulandum.png").write_bytes(_png_bytes(demo.mask_b.astype(np.uint8) * 255))
        spec: dict[str, Any] = {
            "format": DEMO_FORMAT,
            "intrinsics": _intrinsics_json(demo.intrinsics),
            "depth": {"encoding": depth_encoding, "scale": depth_scale if depth_encoding == "png_uint16" else 1.0},
            "frames": frames,
            "masks": {"manipulator": "masks/manipulator.png", "manipulandum": "masks/manipulandum.png"},
        }
        poses = {}
        for key, arr in (("manipulator", demo.poses_a), ("manipulandum", demo.poses_b)):
            if arr is not None:
                np.save(tmp / f"poses_{key}.npy", np.asarray(arr, dtype=np.float64), allow_pickle=False)
                poses[key] = f"poses_{key}.npy"
        if poses:
            spec["poses"] = poses
        spec["meta"] = demo.meta
        (tmp / "demo.json").write_text(json.dumps(spec, indent=1))

    return _write_dir_atomically(Path(path), fill, overwrite)


# ----------------------------------------------------------------------------------------- scenes
def load_scene(path: str | os.PathLike) -> Scene:
    """Read and validate a ``semcorr.scene/1`` directory. Masks are optional (None when absent)."""
    root = Path(path)
    spec, where, intr, shape, enc, scale = _read_header(root, "scene.json", SCENE_FORMAT)
    color = read_color(_resolve(root, spec.get("color"), where, "color"), shape)
    depth = read_depth(_resolve(root, spec.get("depth_file"), where, "depth_file"), enc, scale, shape, where)
    masks = spec.get("masks") or {}
    if not isinstance(masks, dict):
        raise _fail(where, '"masks" must be an object {"manipulator": png, "manipulandum": png} or null')
    out = {}
    for key in ("manipulator", "manipulandum"):
        rel = masks.get(key)
        out[key] = None if rel is None else read_mask(_resolve(root, rel, where, f"masks.{key}"), shape, depth)
    return Scene(RGBDFrame(color, depth), intr, out["manipulator"], out["manipulandum"], name=root.name,
                 meta=spec["meta"])


def save_scene(
    scene: Scene,
    path: str | os.PathLike,
    depth_encoding: str = "png_uint16",
    depth_scale: float = 0.001,
    overwrite: bool = False,
) -> Path:
    """Write ``scene`` as a ``semcorr.scene/1`` directory (validated first, written atomically)."""
    if depth_encoding not in DEPTH_ENCODINGS:
        raise ValueError(f"depth_encoding must be one of {DEPTH_ENCODINGS}, got {depth_encoding!r}")
    where = f"scene {scene.name!r}"
    intr = check_intrinsics(scene.intrinsics, where + " intrinsics")
    shape = (intr.height, intr.width)
    check_color(scene.frame.color, shape, where + " color")
    check_depth_array(scene.frame.depth, shape, where + " depth")
    for name in ("mask_a", "mask_b"):
        if getattr(scene, name) is not None:
            check_mask(getattr(scene, name), shape, f"{where} {name}", scene.frame.depth)
    _json_meta(scene.meta, where)

    def fill(tmp: Path) -> None:
        data, suffix = _encode_depth(scene.frame.depth, depth_encoding, depth_scale)
        (tmp / "color.png").write_bytes(_png_bytes(np.ascontiguousarray(scene.frame.color)))
        (tmp / f"depth{suffix}").write_bytes(data)
        masks = {}
        for key, m in (("manipulator", scene.mask_a), ("manipulandum", scene.mask_b)):
            if m is not None:
                (tmp / f"mask_{key}.png").write_bytes(_png_bytes(m.astype(np.uint8) * 255))
                masks[key] = f"mask_{key}.png"
        spec = {
            "format": SCENE_FORMAT,
            "intrinsics": _intrinsics_json(scene.intrinsics),
            "depth": {"encoding": depth_encoding, "scale": depth_scale if depth_encoding == "png_uint16" else 1.0},
            "color": "color.png",
            "depth_file": f"depth{suffix}",
            "masks": masks or None,
            "meta": scene.meta,
        }
        (tmp / "scene.json").write_text(json.dumps(spec, indent=1))

    return _write_dir_atomically(Path(path), fill, overwrite)


__all__ = [
    "DEMO_FORMAT", "SCENE_FORMAT", "DataFormatError", "load_demonstration", "save_demonstration",
    "load_scene", "save_scene", "validate_demonstration", "parse_intrinsics",
]
