"""On-disk format of demonstrations (``semcorr.demo/1``) and novel scenes (``semcorr.scene/1``).

The format is documented for people writing it by hand in ``docs/data-format.md``. The loaders validate
everything and raise :class:`DataFormatError` (a :class:`~semcorr.errors.SemcorrError` and a ``ValueError``)
naming the file, the field and the fix: JSON fields the format does not define are refused (with the
closest known name), unreadable or truncated images name the field that points to them, negative depth and
a manipulator mask that is the manipulandum's are refused.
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

from semcorr.errors import InputError
from semcorr.types import Demonstration, Intrinsics, RGBDFrame, Scene

DEMO_FORMAT = "semcorr.demo/1"
SCENE_FORMAT = "semcorr.scene/1"
DEPTH_ENCODINGS = ("png_uint16", "npy_float32")
#: plausible range of the median valid depth, metres
MEDIAN_DEPTH_RANGE = (0.01, 20.0)
#: tolerance on ``R^T R = I`` for poses
ROTATION_TOL = 1e-4
#: the two object masks may overlap on a few boundary pixels, not be (nearly) the same region
MAX_MASK_IOU = 0.5
#: the fields each JSON object of the format may have (``meta`` is free-form and not checked inside)
INTRINSICS_FIELDS = ("fx", "fy", "cx", "cy", "width", "height")
DEPTH_FIELDS = ("encoding", "scale")
ROLE_FIELDS = ("manipulator", "manipulandum")
FRAME_FIELDS = ("color", "depth")
DEMO_FIELDS = ("format", "intrinsics", "depth", "frames", "masks", "poses", "meta")
SCENE_FIELDS = ("format", "intrinsics", "depth", "color", "depth_file", "masks", "meta")


class DataFormatError(InputError):
    """A demonstration or scene on disk (or in memory, before writing) breaks the format."""


# ----------------------------------------------------------------------------------------- validation
def _fail(where: str, msg: str) -> DataFormatError:
    return DataFormatError(f"{where}: {msg}")


def _finite_number(v: Any) -> float | None:
    """``v`` as a finite float, or None when it is not a JSON number (``true`` is not one) or not finite."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    try:
        f = float(v)
    except OverflowError:  # an integer beyond the float range
        return None
    return f if math.isfinite(f) else None


def _short(v: Any, limit: int = 60) -> str:
    """``repr(v)``, cut to ``limit`` characters for a one-line message."""
    text = repr(v)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def check_fields(obj: dict, known: tuple[str, ...], where: str, field: str = "") -> None:
    """Refuse keys of the JSON object ``obj`` (field ``field`` of the file ``where``; "" = the top level)
    that the format does not define, suggesting the closest known name: a typo must not silently change
    what is loaded (``"mask"`` for ``"masks"`` would drop the masks)."""
    import difflib

    unknown = [k for k in obj if k not in known]
    if not unknown:
        return
    k = _short(unknown[0])[1:-1]
    close = difflib.get_close_matches(str(unknown[0]), known, n=1, cutoff=0.6)
    inside = f'"{field}"' if field else "the top level"
    hint = f'did you mean "{close[0]}"? ' if close else ""
    more = f" ({len(unknown) - 1} more unknown: {', '.join(map(_short, unknown[1:4]))})" if len(unknown) > 1 else ""
    extra = ' Free-form information belongs in "meta".' if not field else ""
    raise _fail(where, f'unknown field "{f"{field}." if field else ""}{k}" in {inside}{more}; {hint}the known '
                f'fields are {", ".join(known)}.{extra}')


def parse_intrinsics(d: Any, where: str) -> Intrinsics:
    """Validated :class:`Intrinsics` from the ``"intrinsics"`` JSON object (``where`` names the file)."""
    if not isinstance(d, dict):
        raise _fail(where, 'field "intrinsics" is missing or not an object; give {"fx", "fy", "cx", "cy", '
                    '"width", "height"} in pixels')
    check_fields(d, INTRINSICS_FIELDS, where, "intrinsics")
    missing = [k for k in INTRINSICS_FIELDS if k not in d]
    if missing:
        raise _fail(where, f'"intrinsics" lacks {", ".join(missing)} (pixels; width/height of the images)')
    for k in ("width", "height"):
        v = _finite_number(d[k])
        if v is None or v != int(v) or v <= 0:
            raise _fail(where, f'"intrinsics.{k}" must be a positive integer number of pixels, got {_short(d[k])}')
    w, h = int(d["width"]), int(d["height"])
    vals = {}
    for k in ("fx", "fy", "cx", "cy"):
        v = _finite_number(d[k])
        if v is None:
            raise _fail(where, f'"intrinsics.{k}" must be a finite number of pixels, got {_short(d[k])}')
        vals[k] = v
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
    check_fields(d, DEPTH_FIELDS, where, "depth")
    enc = d.get("encoding")
    if not isinstance(enc, str) or enc not in DEPTH_ENCODINGS:
        raise _fail(where, f'"depth.encoding" = {_short(enc)}; must be one of {", ".join(DEPTH_ENCODINGS)}')
    raw = d.get("scale", 0.001 if enc == "png_uint16" else 1.0)
    scale = _finite_number(raw)
    if scale is None or scale <= 0:
        raise _fail(where, f'"depth.scale" must be a positive number (metres per PNG unit, 0.001 for '
                    f"millimetres), got {_short(raw)}")
    return enc, scale


def check_depth(depth: np.ndarray, where: str, scale_hint: str = "") -> None:
    """Depth (H, W) metres: no negative value, not all invalid, median of valid values plausible.

    Depth is a distance along the optical axis: a negative value is not a measurement but a broken
    conversion (a signed type, an offset, a disparity map), so it is refused, with the count and the most
    negative value, rather than guessed at. Invalid pixels are 0 (or NaN/inf in ``.npy``)."""
    negative = np.isfinite(depth) & (depth < 0)
    if negative.any():
        n = int(negative.sum())
        raise _fail(where, f"{n} of {depth.size} depth pixels are negative (min {float(depth[negative].min()):.4g} m); "
                    "depth is the distance in front of the camera, >= 0: mark invalid pixels with 0 (or NaN in "
                    ".npy) and check the conversion (a signed type, an offset or a disparity map?)")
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


def check_mask_pair(mask_a: np.ndarray, mask_b: np.ndarray, where: str) -> None:
    """The manipulator's and the manipulandum's masks must mark different objects: refused when they are
    identical or overlap with an IoU above :data:`MAX_MASK_IOU` (the same file given twice, or one object
    masked twice)."""
    a, b = np.asarray(mask_a, bool), np.asarray(mask_b, bool)
    inter, union = int((a & b).sum()), int((a | b).sum())
    if union and inter / union > MAX_MASK_IOU:
        same = "are identical" if inter == union else f"overlap on {inter} pixels (IoU {inter / union:.2f})"
        raise _fail(where, f"the manipulator and manipulandum masks {same}; each must mark its own object "
                    "(the one that moves, the one it interacts with)")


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
        raise _fail(where, f'"{field}" must be a file path relative to {root}, got {_short(rel)}')
    try:
        path = (root / rel) if not os.path.isabs(rel) else Path(rel)
        exists = path.is_file()
    except (OSError, ValueError) as exc:  # a name too long, a NUL byte
        raise _fail(where, f'"{field}" = {_short(rel)} is not a usable file path ({exc})') from None
    if not exists:
        what = "is a folder, not a file" if path.is_dir() else "does not exist"
        raise _fail(where, f'"{field}" = {_short(rel)}: file {path} {what}')
    return path


def _pointed_by(path: Path, field: str | None, where: str | None) -> str:
    """``'frames/0_color.png (field "frames[0].color" of demo.json)'``: the file and what points to it."""
    return f'{path} (field "{field}" of {Path(where).name})' if field and where else str(path)


def _open_image(path: Path, what: str, shape: tuple[int, int], field: str | None, where: str | None) -> Any:
    """Decode the image file ``path`` with PIL: (PIL image, already loaded); a file that is not an image,
    is truncated or has the wrong size is a :class:`DataFormatError` naming the file and ``field``."""
    from PIL import Image, UnidentifiedImageError

    loc = _pointed_by(path, field, where)
    try:
        im = Image.open(path)
    except UnidentifiedImageError:
        raise _fail(loc, f"not an image file ({path.stat().st_size} bytes that no image format reads); the {what} "
                    "must be a PNG (see docs/data-format.md)") from None
    except Image.DecompressionBombError as exc:
        raise _fail(loc, f"the {what} is far too large ({exc})") from None
    except OSError as exc:
        raise _fail(loc, f"cannot open the {what}: {exc.strerror or exc}") from None
    with im:
        if (im.height, im.width) != tuple(shape):
            raise _fail(loc, f"{what} is {im.width}x{im.height} (WxH) but the intrinsics say {shape[1]}x{shape[0]}")
        try:
            im.load()
        except Exception as exc:  # PIL's decoders raise OSError, SyntaxError, ValueError, EOFError, …
            reason = " ".join(str(exc).split())[:120] or type(exc).__name__
            raise _fail(loc, f"the {what} cannot be decoded ({reason}): the file is truncated or damaged; write it "
                        "again") from None
        return im.copy()  # decoded: usable after the file is closed


def read_color(path: Path, shape: tuple[int, int], field: str | None = None, where: str | None = None) -> np.ndarray:
    """(H, W, 3) uint8 RGB from an 8-bit RGB PNG (or JPEG). ``field``/``where``: the JSON field and file
    that name ``path``, for the error message."""
    im = _open_image(path, "colour image", shape, field, where)
    if im.mode != "RGB":
        raise _fail(_pointed_by(path, field, where), f"colour image mode is {im.mode!r}; it must be 8-bit RGB "
                    "(convert it, e.g. PIL Image.convert('RGB'))")
    color = np.asarray(im, dtype=np.uint8).copy()
    return check_color(color, shape, _pointed_by(path, field, where))


def read_mask(path: Path, shape: tuple[int, int], depth: np.ndarray | None, field: str | None = None,
              where: str | None = None) -> np.ndarray:
    """(H, W) bool from an 8-bit single-channel PNG, nonzero = object."""
    im = _open_image(path, "mask", shape, field, where)
    if im.mode not in ("L", "1", "P"):
        raise _fail(_pointed_by(path, field, where), f"mask image mode is {im.mode!r}; it must be an 8-bit "
                    "single-channel PNG (mode 'L'), nonzero = object")
    mask = np.asarray(im)
    return check_mask(mask, shape, _pointed_by(path, field, where), depth)


def read_depth(path: Path, encoding: str, scale: float, shape: tuple[int, int], where: str,
               field: str | None = None) -> np.ndarray:
    """(H, W) float32 metres, 0 where invalid. ``where``: the JSON file naming ``path`` (in field ``field``)."""
    loc = _pointed_by(path, field, where)
    if encoding == "png_uint16":
        if path.suffix.lower() != ".png":
            raise _fail(loc, f'depth file {path.name} is not a .png but "depth.encoding" is "png_uint16"; '
                        'use "npy_float32" for .npy files')
        import cv2

        raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise _fail(loc, f"the depth PNG cannot be decoded ({path.stat().st_size} bytes): the file is truncated, "
                        "damaged or not a PNG; write it again (16-bit single-channel, see docs/data-format.md)")
        if raw.ndim != 2:
            raise _fail(loc, f"depth PNG has {raw.shape[2]} channels; it must be single-channel 16-bit "
                        "(uint16, metres = value * depth.scale)")
        if raw.dtype != np.uint16:
            raise _fail(loc, f"depth PNG is {raw.dtype} ({raw.dtype.itemsize * 8}-bit); it must be 16-bit "
                        "(uint16, e.g. millimetres with depth.scale = 0.001). 8-bit depth loses precision")
        depth = raw.astype(np.float32) * np.float32(scale)
        hint = f'"depth.scale" = {scale} metres per unit; millimetre PNGs use 0.001.'
    else:
        if path.suffix.lower() != ".npy":
            raise _fail(loc, f'depth file {path.name} is not a .npy but "depth.encoding" is "npy_float32"; '
                        'use "png_uint16" for 16-bit PNGs')
        try:
            raw = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise _fail(loc, f"cannot read the depth .npy (truncated, damaged or not a NumPy file: {exc})") from None
        if raw.ndim != 2:
            raise _fail(loc, f"depth array must be (H, W), got shape {raw.shape}")
        if not np.issubdtype(raw.dtype, np.floating):
            raise _fail(loc, f"npy_float32 depth must be float32 metres, got {raw.dtype} (integer "
                        'depth belongs in a 16-bit PNG with "encoding": "png_uint16" and a "scale")')
        depth = np.where(np.isfinite(raw), raw, 0).astype(np.float32)
        hint = "npy_float32 depth must be in metres."
    if depth.shape != tuple(shape):
        raise _fail(loc, f"depth image is {depth.shape[1]}x{depth.shape[0]} (WxH) but intrinsics say "
                    f"{shape[1]}x{shape[0]}")
    check_depth(depth, loc, hint)
    return depth


def _read_json(path: Path, expected_format: str) -> dict:
    if not path.is_file():
        raise DataFormatError(f"{path}: file not found (a {expected_format} directory holds "
                              f"{path.name}; see docs/data-format.md)")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{path}: not UTF-8 text (byte {exc.start}); it must be a JSON file "
                              "(see docs/data-format.md)") from None
    except OSError as exc:
        raise DataFormatError(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    try:
        spec = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataFormatError(f"{path}: not valid JSON: {exc}") from None
    except (ValueError, RecursionError) as exc:  # e.g. a 5000-digit number, nesting too deep
        raise DataFormatError(f"{path}: not usable JSON: {str(exc)[:120] or type(exc).__name__}") from None
    if not isinstance(spec, dict):
        raise DataFormatError(f"{path}: top level must be a JSON object")
    fmt = spec.get("format")
    if fmt != expected_format:
        raise DataFormatError(f'{path}: unknown "format" {_short(fmt)}; this semcorr reads {expected_format!r} '
                              "(see docs/data-format.md)")
    meta = spec.get("meta")
    if meta is None:  # optional: absent or null is an empty object
        spec["meta"] = {}
    elif not isinstance(meta, dict):
        raise DataFormatError(f'{path}: "meta" must be a JSON object, got {type(meta).__name__}')
    return spec


def _read_header(root: Path, filename: str, fmt: str,
                 fields: tuple[str, ...]) -> tuple[dict, str, Intrinsics, tuple[int, int], str, float]:
    """The JSON description of a demo/scene folder (top-level ``fields`` only) with its intrinsics, image
    shape and depth encoding."""
    where = str(root / filename)
    if not root.is_dir():
        raise DataFormatError(f"{root}: " + ("no such folder" if not root.exists() else "not a folder") +
                              f"; a {fmt} is a folder holding {filename} (see docs/data-format.md)")
    spec = _read_json(root / filename, fmt)
    check_fields(spec, fields, where)
    intr = parse_intrinsics(spec.get("intrinsics"), where)
    enc, scale = parse_depth_spec(spec.get("depth"), where)
    return spec, where, intr, (intr.height, intr.width), enc, scale


# ----------------------------------------------------------------------------------------- demonstrations
def load_demonstration(path: str | os.PathLike) -> Demonstration:
    """Read and validate a ``semcorr.demo/1`` directory. ``name`` is the directory name."""
    root = Path(path)
    spec, where, intr, shape, enc, scale = _read_header(root, "demo.json", DEMO_FORMAT, DEMO_FIELDS)
    frames_spec = spec.get("frames")
    if not isinstance(frames_spec, list) or not frames_spec:
        raise _fail(where, '"frames" must be a non-empty list of {"color": ..., "depth": ...}')
    # the whole JSON structure and every file's existence first, then the files' contents
    for i, f in enumerate(frames_spec):
        if isinstance(f, dict):
            check_fields(f, FRAME_FIELDS, where, f"frames[{i}]")
        if not isinstance(f, dict) or "color" not in f or "depth" not in f:
            raise _fail(where, f'"frames[{i}]" must be an object with "color" and "depth" file paths')
    masks = spec.get("masks")
    if isinstance(masks, dict):
        check_fields(masks, ROLE_FIELDS, where, "masks")
    if not isinstance(masks, dict) or "manipulator" not in masks or "manipulandum" not in masks:
        raise _fail(where, '"masks" must give "manipulator" and "manipulandum" first-frame mask PNGs')
    poses = spec.get("poses") or {}
    if not isinstance(poses, dict):
        raise _fail(where, '"poses" must be an object {"manipulator": file.npy, "manipulandum": file.npy}')
    check_fields(poses, ROLE_FIELDS, where, "poses")
    files = {f"frames[{i}].{k}": _resolve(root, f[k], where, f"frames[{i}].{k}")
             for i, f in enumerate(frames_spec) for k in FRAME_FIELDS}
    files.update({f"masks.{k}": _resolve(root, masks[k], where, f"masks.{k}") for k in ROLE_FIELDS})
    files.update({f"poses.{k}": _resolve(root, poses[k], where, f"poses.{k}") for k in ROLE_FIELDS
                  if poses.get(k) is not None})
    frames = []
    for i in range(len(frames_spec)):
        color = read_color(files[f"frames[{i}].color"], shape, f"frames[{i}].color", where)
        depth = read_depth(files[f"frames[{i}].depth"], enc, scale, shape, where, f"frames[{i}].depth")
        frames.append(RGBDFrame(color, depth))
    mask_a = read_mask(files["masks.manipulator"], shape, frames[0].depth, "masks.manipulator", where)
    mask_b = read_mask(files["masks.manipulandum"], shape, frames[0].depth, "masks.manipulandum", where)
    check_mask_pair(mask_a, mask_b, f"{where}, masks")
    loaded = {}
    for key in ROLE_FIELDS:
        p = files.get(f"poses.{key}")
        if p is None:
            loaded[key] = None
            continue
        try:
            arr = np.load(p, allow_pickle=False)
        except Exception as exc:
            raise _fail(_pointed_by(p, f"poses.{key}", where), "cannot read the poses .npy (truncated, damaged or "
                        f"not a NumPy file: {exc})") from None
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
    check_mask_pair(demo.mask_a, demo.mask_b, where)
    for name in ("poses_a", "poses_b"):
        if getattr(demo, name) is not None:
            check_poses(getattr(demo, name), len(demo.frames), f"{where} {name}")
    _json_meta(demo.meta, where)


def _json_meta(meta: Any, where: str) -> str:
    if meta is None:  # optional
        return "{}"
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
        spec["meta"] = demo.meta or {}
        (tmp / "demo.json").write_text(json.dumps(spec, indent=1))

    return _write_dir_atomically(Path(path), fill, overwrite)


# ----------------------------------------------------------------------------------------- scenes
def load_scene(path: str | os.PathLike) -> Scene:
    """Read and validate a ``semcorr.scene/1`` directory. Masks are optional (None when absent)."""
    root = Path(path)
    spec, where, intr, shape, enc, scale = _read_header(root, "scene.json", SCENE_FORMAT, SCENE_FIELDS)
    masks = spec.get("masks") or {}
    if not isinstance(masks, dict):
        raise _fail(where, '"masks" must be an object {"manipulator": png, "manipulandum": png} or null')
    check_fields(masks, ROLE_FIELDS, where, "masks")
    color = read_color(_resolve(root, spec.get("color"), where, "color"), shape, "color", where)
    depth = read_depth(_resolve(root, spec.get("depth_file"), where, "depth_file"), enc, scale, shape, where,
                       "depth_file")
    out = {}
    for key in ROLE_FIELDS:
        rel = masks.get(key)
        out[key] = None if rel is None else read_mask(_resolve(root, rel, where, f"masks.{key}"), shape, depth,
                                                      f"masks.{key}", where)
    if out["manipulator"] is not None and out["manipulandum"] is not None:
        check_mask_pair(out["manipulator"], out["manipulandum"], f"{where}, masks")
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
    if scene.mask_a is not None and scene.mask_b is not None:
        check_mask_pair(scene.mask_a, scene.mask_b, where)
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
            "meta": scene.meta or {},
        }
        (tmp / "scene.json").write_text(json.dumps(spec, indent=1))

    return _write_dir_atomically(Path(path), fill, overwrite)


__all__ = [
    "DEMO_FORMAT", "SCENE_FORMAT", "DataFormatError", "load_demonstration", "save_demonstration",
    "load_scene", "save_scene", "validate_demonstration", "parse_intrinsics",
]
