"""Training pairs for the cross-pose model: storage (.npz), augmented datasets and the Lightning
data module.

A :class:`TrainingPair` is one demonstrated interaction: the manipulator A and manipulandum B point clouds
(metres, one common frame, usually the demo camera) with per-point features, and ``T_goal_from_start``
moving A from its given pose to its interaction pose in that frame.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import lightning as L
import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch.utils.data import DataLoader, Dataset, Sampler

from semcorr.errors import InputError
from semcorr.geometry import transform_points
from semcorr.paths import atomic_write_bytes

_ARRAYS = ("points_a", "feats_a", "points_b", "feats_b", "T_goal_from_start")
_OPTIONAL = ("up", "later_a", "feats_a_copies", "feats_b_copies")


@dataclass
class TrainingPair:
    """``points_a`` (N, 3) / ``points_b`` (M, 3) float32 metres; ``feats_a`` (N, C) / ``feats_b`` (M, C)
    float32 (C may be 0); ``T_goal_from_start`` (4, 4) float64 rigid; ``meta``: JSON-serialisable dict
    (backbone name/config, source, ...); ``up``: (3,) unit world-up direction (against gravity) in the pair's
    frame, e.g. the table normal seen by the demo camera, or None when unknown. ``later_a``: (K, 3) float32
    more points of A, seen in the demonstration's later frames and moved back to A's placement in ``points_a``
    (:func:`semcorr.perception.later_view.later_view`), or None: not trained on, but shown to a model that keeps
    what A looks like (:meth:`~semcorr.contracts.model.CrossPoseModel.observe_training_pairs`).
    ``feats_a_copies`` / ``feats_b_copies``: (K, N, C) / (K, M, C) float32 descriptors of the same points in K
    photometric copies of the demonstration's image (:func:`semcorr.perception.pipeline.feature_copies`), or
    None; training draws one of the K + 1 versions per sample (0: ``feats_a``/``feats_b``)."""

    points_a: np.ndarray
    feats_a: np.ndarray
    points_b: np.ndarray
    feats_b: np.ndarray
    T_goal_from_start: np.ndarray
    meta: dict = field(default_factory=dict)
    up: np.ndarray | None = None
    later_a: np.ndarray | None = None
    feats_a_copies: np.ndarray | None = None
    feats_b_copies: np.ndarray | None = None

    @property
    def feature_dim(self) -> int:
        return int(self.feats_a.shape[1])

    @property
    def feature_copies(self) -> int:
        """K, the photometric copies of the descriptors the pair holds (0: none)."""
        return 0 if self.feats_a_copies is None else int(self.feats_a_copies.shape[0])


def validate_pair(pair: TrainingPair, where: str = "training pair") -> TrainingPair:
    """Check shapes, finiteness and rigidity; return the pair with canonical dtypes or raise InputError (a ValueError)
    naming ``where`` and the field."""
    arrays = {}
    for name in _ARRAYS:
        arr = np.asarray(getattr(pair, name))
        if not np.issubdtype(arr.dtype, np.floating) and not np.issubdtype(arr.dtype, np.integer):
            raise InputError(f"{where}: field {name!r} must be a numeric array, got dtype {arr.dtype}")
        arrays[name] = arr
    for obj in ("a", "b"):
        pts, feats = arrays[f"points_{obj}"], arrays[f"feats_{obj}"]
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
            raise InputError(f"{where}: field 'points_{obj}' must be (N, 3) with N > 0, got shape {pts.shape}")
        if feats.ndim != 2 or feats.shape[0] != pts.shape[0]:
            raise InputError(
                f"{where}: field 'feats_{obj}' must be (N, C) with one row per point of 'points_{obj}' "
                f"(N = {pts.shape[0]}), got shape {feats.shape}"
            )
        if not (np.isfinite(pts).all() and np.isfinite(feats).all()):
            raise InputError(f"{where}: 'points_{obj}' / 'feats_{obj}' contain NaN or inf; filter invalid points first")
    if arrays["feats_a"].shape[1] != arrays["feats_b"].shape[1]:
        raise InputError(
            f"{where}: 'feats_a' has C = {arrays['feats_a'].shape[1]} but 'feats_b' has C = "
            f"{arrays['feats_b'].shape[1]}; both objects need features from the same backbone"
        )
    T = arrays["T_goal_from_start"].astype(np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise InputError(f"{where}: field 'T_goal_from_start' must be a finite (4, 4) matrix, got shape {T.shape}")
    R = T[:3, :3]
    if (
        np.abs(R.T @ R - np.eye(3)).max() > 1e-4
        or abs(np.linalg.det(R) - 1) > 1e-4
        or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6
    ):
        raise InputError(
            f"{where}: field 'T_goal_from_start' is not a rigid transform (rotation block must be orthonormal "
            "with det +1, last row [0, 0, 0, 1]); re-orthonormalise it (e.g. scipy Rotation.from_matrix)"
        )
    up = None
    if pair.up is not None:
        up = np.asarray(pair.up, dtype=np.float64)
        if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) < 1e-6:
            raise InputError(f"{where}: field 'up' must be a finite non-zero 3-vector (world up in the pair's "
                             f"frame) or None, got {pair.up!r}")
        up = up / np.linalg.norm(up)
    later_a = None
    if pair.later_a is not None:
        later_a = np.asarray(pair.later_a)
        if later_a.ndim != 2 or later_a.shape[1] != 3 or not np.issubdtype(later_a.dtype, np.number) \
                or not np.isfinite(later_a).all():
            raise InputError(f"{where}: field 'later_a' must be a finite (K, 3) array of points (more of A, in its "
                             f"placement in 'points_a') or None, got shape {later_a.shape}")
        later_a = later_a.astype(np.float32)
    copies = _validate_copies(pair, arrays, where)
    return TrainingPair(
        points_a=arrays["points_a"].astype(np.float32),
        feats_a=arrays["feats_a"].astype(np.float32),
        points_b=arrays["points_b"].astype(np.float32),
        feats_b=arrays["feats_b"].astype(np.float32),
        T_goal_from_start=T,
        meta=dict(pair.meta),
        up=up,
        later_a=later_a,
        **copies,
    )


def _validate_copies(pair: TrainingPair, arrays: dict[str, np.ndarray], where: str) -> dict[str, np.ndarray | None]:
    """The pair's ``feats_*_copies`` as float32, checked: both or neither, (K, N, C) for each object's (N, C)
    descriptors, the same K, finite."""
    given = {obj: getattr(pair, f"feats_{obj}_copies") for obj in ("a", "b")}
    if all(v is None for v in given.values()):
        return {"feats_a_copies": None, "feats_b_copies": None}
    if any(v is None for v in given.values()):
        raise InputError(f"{where}: 'feats_a_copies' and 'feats_b_copies' come together (the copies of one image); "
                         "give both or neither")
    out, ks = {}, set()
    for obj, copies in given.items():
        copies = np.asarray(copies)
        feats = arrays[f"feats_{obj}"]
        if copies.ndim != 3 or copies.shape[1:] != feats.shape or not np.issubdtype(copies.dtype, np.number):
            raise InputError(f"{where}: field 'feats_{obj}_copies' must be (K, N, C) = (K, {feats.shape[0]}, "
                             f"{feats.shape[1]}) like 'feats_{obj}', got shape {copies.shape}")
        if not np.isfinite(copies).all():
            raise InputError(f"{where}: 'feats_{obj}_copies' contain NaN or inf")
        ks.add(copies.shape[0])
        out[f"feats_{obj}_copies"] = copies.astype(np.float32)
    if len(ks) != 1:
        raise InputError(f"{where}: 'feats_a_copies' and 'feats_b_copies' hold {sorted(ks)} copies; they must hold "
                         "the same number (one per copy of the image)")
    return out


def save_pair(path: str | Path, pair: TrainingPair) -> Path:
    """Write ``pair`` to ``path`` (.npz, atomic); ``meta`` is stored as JSON."""
    pair = validate_pair(pair, f"save_pair({path})")
    buf = io.BytesIO()
    extra = {name: getattr(pair, name) for name in _OPTIONAL if getattr(pair, name) is not None}
    np.savez(buf, **{name: getattr(pair, name) for name in _ARRAYS}, **extra, meta=np.array(json.dumps(pair.meta)))
    return atomic_write_bytes(path, buf.getvalue())


def load_pair(path: str | Path) -> TrainingPair:
    """Read a pair written by :func:`save_pair`; ValueError naming the file and field when it is broken."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"training pair file {path} does not exist; check the `pairs` paths")
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(f"{path}: not a readable .npz training pair ({type(exc).__name__}: {exc})") from exc
    with data:
        missing = [name for name in (*_ARRAYS, "meta") if name not in data.files]
        if missing:
            raise InputError(f"{path}: missing field(s) {missing}; write pairs with semcorr.model.data.save_pair")
        try:
            meta = json.loads(str(data["meta"]))
        except json.JSONDecodeError as exc:
            raise InputError(f"{path}: field 'meta' is not valid JSON ({exc})") from exc
        pair = TrainingPair(**{name: data[name] for name in _ARRAYS}, meta=meta,
                            **{name: data[name] if name in data.files else None for name in _OPTIONAL})
    return validate_pair(pair, str(path))


SCENE_ROTATIONS = ("none", "upright", "arbitrary")


def _rotation(rng: np.random.Generator, mode: str, up_axis: np.ndarray) -> np.ndarray:
    if mode == "none":  # draws nothing
        return np.eye(3)
    if mode == "arbitrary":
        return Rotation.random(random_state=rng).as_matrix()
    return Rotation.from_rotvec(rng.uniform(-np.pi, np.pi) * up_axis).as_matrix()


def _view_direction(rng: np.random.Generator, up: np.ndarray, elevation_deg: tuple[float, float]) -> np.ndarray:
    """(3,) unit direction towards a random camera: uniform azimuth about ``up``, elevation above the
    horizontal plane uniform in ``elevation_deg``."""
    e1 = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(up, e1)
    az, el = rng.uniform(-np.pi, np.pi), np.deg2rad(rng.uniform(*elevation_deg))
    return np.cos(el) * (np.cos(az) * e1 + np.sin(az) * e2) + np.sin(el) * up


def visible_rows(normals: np.ndarray, view: np.ndarray, min_keep: float) -> np.ndarray:
    """Rows of an (N, 3) unit-normal cloud facing the (3,) ``view`` direction (``n · view > 0``), or
    the ``ceil(min_keep · N)`` most facing rows when fewer face it; sorted row indices (K,)."""
    score = normals @ view
    rows = np.flatnonzero(score > 0)
    need = int(np.ceil(min_keep * len(score)))
    if len(rows) < need:
        rows = np.sort(np.argsort(-score, kind="stable")[:need])
    return rows


def _about(R: np.ndarray, centre: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """4×4 transform rotating by R about ``centre`` then translating by ``shift``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = centre + shift - R @ centre
    return T


def check_augmentation(where: str, *, scale_augment: float, view_augment: float, feature_dropout: float,
                       feature_noise: float, scene_rotation: str) -> None:
    """InputError naming ``where`` and the setting for an augmentation setting out of its range."""
    if not 0.0 <= scale_augment <= 1.0:
        raise InputError(f"{where}: scale_augment must be in [0, 1] (the largest relative change of "
                         f"size, e.g. 0.2 for 1/1.2–1.2), got {scale_augment}")
    for name, value in (("view_augment", view_augment), ("feature_dropout", feature_dropout)):
        if not 0.0 <= value <= 1.0:
            raise InputError(f"{where}: {name} must be in [0, 1] (a probability), got {value}")
    if feature_noise < 0:
        raise InputError(f"{where}: feature_noise must be >= 0, got {feature_noise}")
    if scene_rotation not in SCENE_ROTATIONS:
        raise InputError(f"{where}: scene_rotation must be one of {SCENE_ROTATIONS}, got {scene_rotation!r}")


class CrossPoseDataset(Dataset):
    """``length`` augmented samples drawn from ``pairs``; sample ``i`` is a deterministic function of
    ``(seed, i)``.

    Sample ``i`` uses pair ``i % len(pairs)``: a random subset of ``num_points`` points per object (with
    replacement when an object has fewer); A moved by a random rigid transform (rotation about its centroid:
    ``rotation="arbitrary"``, a yaw about the up direction for ``"upright"``, none for ``"none"``: for a
    model that follows rotations by construction, ``CrossPoseModel.se3_equivariant``); translation
    N(0, ``translation_std``) m per axis); then the whole scene rotated about B's centroid
    (``scene_rotation``: ``"none"``, ``"upright"`` = yaw about up, or ``"arbitrary"``) and shifted by
    N(0, ``translation_std``); the ground truth recomputed. The up direction is the pair's ``up`` when
    known, else ``up_axis``; yaws leave it unchanged (an arbitrary scene rotation turns it too).

    ``view_augment``: probability, per object and sample, of keeping only the points a second camera
    would also see (back-face culling): normals are estimated once per pair and oriented towards the
    pair frame's origin (the demo camera), a view direction is drawn at a uniform azimuth about up and an
    elevation in ``view_elevation_deg`` (degrees), and the points whose normals face away are dropped
    (at least ``view_min_keep`` of them are kept, the most facing). A single demo view then stands in
    for the other sides a novel scene's camera sees of the same parts.

    ``scale_augment``: the whole scene (both objects and the goal) is also scaled about B's centroid by a
    factor ``s`` log-uniform in ``[1 / (1 + scale_augment), 1 + scale_augment]`` (0 = off, the default). A
    uniform scale keeps the interaction exact (the goal's rotation is unchanged, its translation scales),
    so one demonstration also stands for the same interaction between larger or smaller objects.
    Returns a dict of float32 tensors ``points_a`` (N, 3), ``feats_a`` (N, C), ``points_b``, ``feats_b``,
    ``T_goal_from_start`` (4, 4), ``up`` (3,), and int64 ``index_a``/``index_b``: which rows were drawn.
    """

    def __init__(
        self,
        pairs: list[TrainingPair],
        length: int,
        num_points: int,
        rotation: str,
        seed: int,
        up_axis: np.ndarray,
        translation_std: float = 0.1,
        scene_rotation: str = "upright",
        feature_dropout: float = 0.0,
        feature_noise: float = 0.0,
        view_augment: float = 0.0,
        view_elevation_deg: tuple[float, float] = (25.0, 65.0),
        view_min_keep: float = 0.3,
        scale_augment: float = 0.0,
    ) -> None:
        check_augmentation("CrossPoseDataset", scale_augment=scale_augment, view_augment=view_augment,
                           feature_dropout=feature_dropout, feature_noise=feature_noise, scene_rotation=scene_rotation)
        if not 0.0 < view_min_keep <= 1.0:
            raise InputError(f"CrossPoseDataset: view_min_keep must be in (0, 1], got {view_min_keep}")
        lo, hi = view_elevation_deg
        if not -90.0 <= lo <= hi <= 90.0:
            raise InputError(f"CrossPoseDataset: view_elevation_deg must be (low, high) within [-90, 90] degrees, "
                             f"got {tuple(view_elevation_deg)}")
        if not pairs:
            raise InputError("CrossPoseDataset: no training pairs; give `pairs`, `synthetic_pairs` or add_pairs()")
        self.pairs, self.length, self.num_points = pairs, length, num_points
        self.rotation, self.seed, self.up_axis = rotation, seed, up_axis
        self.translation_std, self.scene_rotation = translation_std, scene_rotation
        self.feature_dropout, self.feature_noise = feature_dropout, feature_noise
        self.view_augment, self.view_elevation_deg = view_augment, (float(lo), float(hi))
        self.view_min_keep, self.scale_augment = view_min_keep, scale_augment
        self._normals: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _pair_normals(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Unit normals (N, 3), (M, 3) of pair ``k``, oriented towards the frame's origin (computed once)."""
        if k not in self._normals:
            from semcorr.refine import RefineSettings, estimate_normals

            pair, settings = self.pairs[k], RefineSettings()
            self._normals[k] = tuple(  # type: ignore[assignment]
                estimate_normals(p, settings) if len(p) >= 3 else np.zeros((len(p), 3))
                for p in (pair.points_a, pair.points_b))
        return self._normals[k]

    def _rows(self, k: int, which: int, n: int, rng: np.random.Generator, up: np.ndarray) -> np.ndarray:
        """``num_points`` row indices into object ``which`` (0 = A, 1 = B) of pair ``k`` with ``n`` points."""
        if self.view_augment > 0 and rng.random() < self.view_augment:
            normals = self._pair_normals(k)[which]
            rows = visible_rows(normals, _view_direction(rng, up, self.view_elevation_deg), self.view_min_keep)
            return rows[rng.choice(len(rows), self.num_points, replace=len(rows) < self.num_points)]
        return rng.choice(n, self.num_points, replace=n < self.num_points)

    def _features(self, feats: np.ndarray, rng: np.random.Generator, drop: bool) -> torch.Tensor:
        if drop:
            return torch.zeros(feats.shape, dtype=torch.float32)
        if self.feature_noise > 0 and feats.shape[1] > 0:
            noisy = feats + rng.normal(0.0, self.feature_noise / np.sqrt(feats.shape[1]), feats.shape)
            norm = np.linalg.norm(feats, axis=1, keepdims=True)
            feats = noisy / np.maximum(np.linalg.norm(noisy, axis=1, keepdims=True), 1e-12) * norm
        return torch.from_numpy(np.ascontiguousarray(feats, dtype=np.float32))

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng([self.seed, index])
        k = index % len(self.pairs)
        pair = self.pairs[k]
        up = self.up_axis if pair.up is None else np.asarray(pair.up, np.float64)
        idx_a = self._rows(k, 0, len(pair.points_a), rng, up)
        idx_b = self._rows(k, 1, len(pair.points_b), rng, up)
        pa = pair.points_a[idx_a].astype(np.float64)
        pb = pair.points_b[idx_b].astype(np.float64)
        G_a = _about(_rotation(rng, self.rotation, up), pa.mean(0), rng.normal(0, self.translation_std, 3))
        T = pair.T_goal_from_start @ np.linalg.inv(G_a)
        pa = transform_points(G_a, pa)
        R_s = _rotation(rng, self.scene_rotation, up)
        up = R_s @ up
        G_s = _about(R_s, pb.mean(0), rng.normal(0, self.translation_std, 3))
        pa, pb = transform_points(G_s, pa), transform_points(G_s, pb)
        T = G_s @ T @ np.linalg.inv(G_s)
        if self.scale_augment > 0:  # drawn only when on: the samples of earlier runs stay the same
            s = np.exp(rng.uniform(-1.0, 1.0) * np.log1p(self.scale_augment))
            S = np.diag([s, s, s, 1.0])
            S[:3, 3] = (1.0 - s) * pb.mean(0)
            pa, pb = transform_points(S, pa), transform_points(S, pb)
            T = S @ T @ np.linalg.inv(S)  # rotation unchanged, translation scaled: still rigid
        drop = self.feature_dropout > 0 and rng.random() < self.feature_dropout
        feats_a, feats_b = pair.feats_a, pair.feats_b
        if pair.feature_copies:  # drawn only when the pair has copies: the samples of earlier runs stay the same
            copy = int(rng.integers(0, pair.feature_copies + 1))  # 0: the demonstration's own image
            if copy:
                feats_a, feats_b = pair.feats_a_copies[copy - 1], pair.feats_b_copies[copy - 1]
        return {
            "points_a": torch.from_numpy(pa.astype(np.float32)),
            "feats_a": self._features(feats_a[idx_a], rng, drop),
            "points_b": torch.from_numpy(pb.astype(np.float32)),
            "feats_b": self._features(feats_b[idx_b], rng, drop),
            "T_goal_from_start": torch.from_numpy(T.astype(np.float32)),
            "up": torch.from_numpy(up.astype(np.float32)),
            "index_a": torch.from_numpy(idx_a),
            "index_b": torch.from_numpy(idx_b),
        }


class _OffsetSampler(Sampler[int]):
    """Indices ``start, start + 1, …, length - 1`` (``start`` is reset to 0 after each pass); its length stays
    ``length``, so an epoch keeps its number of batches when a pass is resumed."""

    def __init__(self, length: int) -> None:
        self.length, self.start = int(length), 0

    def __len__(self) -> int:
        return self.length

    def __iter__(self):
        start, self.start = self.start, 0
        return iter(range(start, self.length))


class ResumableDataLoader(DataLoader):
    """A DataLoader over a dataset whose sample ``i`` is a function of ``i`` alone (:class:`CrossPoseDataset`),
    in order, that resumes mid-epoch: ``state_dict()`` is how many batches this pass has served and, after
    ``load_state_dict()``, the next pass starts after them. Lightning saves that state in its checkpoints and
    restores it on resume (its stateful-loader interface), so a resumed run trains on the very batches an
    uninterrupted one would."""

    def __init__(self, dataset: Dataset, batch_size: int = 1, sampler=None, shuffle: bool | None = None,
                 **kwargs) -> None:
        # another sampler (Lightning's distributed one, when it rebuilds the loader for several devices) replaces
        # ours: the loader then restarts its pass on resume, as a plain DataLoader does
        self._offset = _OffsetSampler(len(dataset)) if sampler is None else None
        super().__init__(dataset, batch_size=batch_size, sampler=sampler if sampler is not None else self._offset,
                         shuffle=None if sampler is not None else False, **kwargs)
        self._served = 0

    def __iter__(self):
        self._served = self._offset.start // self.batch_size if self._offset is not None else 0
        for batch in super().__iter__():
            self._served += 1
            yield batch

    def state_dict(self) -> dict[str, int]:
        return {"batches_served": int(self._served)}

    def load_state_dict(self, state: dict[str, int]) -> None:
        if self._offset is not None:
            self._offset.start = int(state.get("batches_served", 0)) * self.batch_size


class CrossPoseDataModule(L.LightningDataModule):
    """Training pairs → augmented batches (see :class:`CrossPoseDataset`).

    ``pairs``: .npz files written by :func:`save_pair`; ``synthetic_pairs``: how many synthetic pairs
    (:func:`semcorr.model.synthetic.make_synthetic_pair`, width ``synthetic_feature_dim``) to add;
    in-memory pairs can be added with :meth:`add_pairs` before ``setup``. An epoch is ``steps`` batches of
    ``batch_size`` freshly augmented samples; validation uses ``val_transforms`` fixed random transforms
    per pair (seeded, disjoint from the training draws), and testing as many other ones. ``rotation`` /
    ``scene_rotation``: augmentation of A / of the whole scene (see :class:`CrossPoseDataset`). ``up_axis``:
    world up in the points' frame for pairs that do not carry their own ``up`` (camera frame: -y for a level
    camera). The training loader resumes mid-epoch (:class:`ResumableDataLoader`).
    """

    def __init__(
        self,
        pairs: list[str] = [],  # noqa: B006 - jsonargparse needs a plain default
        synthetic_pairs: int = 0,
        synthetic_feature_dim: int = 16,
        num_points: int = 512,
        batch_size: int = 8,
        steps: int = 1000,
        val_transforms: int = 16,
        rotation: Literal["arbitrary", "upright", "none"] = "arbitrary",
        seed: int = 0,
        up_axis: list[float] = [0.0, -1.0, 0.0],  # noqa: B006
        translation_std: float = 0.1,
        scene_rotation: Literal["none", "upright", "arbitrary"] = "upright",
        feature_dropout: float = 0.0,
        feature_noise: float = 0.0,
        view_augment: float = 0.0,
        scale_augment: float = 0.0,
        num_workers: int = 0,
    ) -> None:
        super().__init__()
        if rotation not in SCENE_ROTATIONS:
            raise InputError(f"CrossPoseDataModule: rotation must be one of {SCENE_ROTATIONS}, got {rotation!r}")
        check_augmentation("CrossPoseDataModule", scale_augment=scale_augment, view_augment=view_augment,
                           feature_dropout=feature_dropout, feature_noise=feature_noise, scene_rotation=scene_rotation)
        for name, value in (("num_points", num_points), ("batch_size", batch_size), ("steps", steps)):
            if value <= 0:
                raise InputError(f"CrossPoseDataModule: {name} must be > 0, got {value} (data.{name}; --data.{name} N)")
        if val_transforms < 0:
            raise InputError(f"CrossPoseDataModule: val_transforms must be >= 0, got {val_transforms} "
                             "(data.val_transforms; --data.val_transforms N)")
        axis = np.asarray(up_axis, dtype=np.float64)
        if axis.shape != (3,) or np.linalg.norm(axis) < 1e-9:
            raise InputError(f"CrossPoseDataModule: up_axis must be a non-zero 3-vector, got {up_axis!r}")
        self.save_hyperparameters()
        self.pair_paths = list(pairs)
        self.synthetic_pairs, self.synthetic_feature_dim = synthetic_pairs, synthetic_feature_dim
        self.num_points, self.batch_size, self.steps = num_points, batch_size, steps
        self.val_transforms, self.rotation, self.seed = val_transforms, rotation, seed
        self.up_axis = axis / np.linalg.norm(axis)
        self.translation_std, self.scene_rotation, self.num_workers = translation_std, scene_rotation, num_workers
        self.feature_dropout, self.feature_noise = feature_dropout, feature_noise
        self.view_augment, self.scale_augment = view_augment, scale_augment
        self._extra: list[TrainingPair] = []
        self._pairs: list[TrainingPair] | None = None
        self.train_set: CrossPoseDataset | None = None
        self.val_set: CrossPoseDataset | None = None
        self.test_set: CrossPoseDataset | None = None

    def add_pairs(self, pairs: list[TrainingPair]) -> None:
        """Add in-memory pairs (call before ``setup``)."""
        self._extra.extend(validate_pair(p, f"add_pairs()[{i}]") for i, p in enumerate(pairs))
        self._pairs = None

    def all_pairs(self) -> list[TrainingPair]:
        """Every pair: files, then synthetic, then added (loaded once)."""
        if self._pairs is None:
            from semcorr.model.synthetic import make_synthetic_pair

            pairs = [load_pair(p) for p in self.pair_paths]
            pairs += [
                make_synthetic_pair(self.seed + i, self.synthetic_feature_dim, max(self.num_points, 256))
                for i in range(self.synthetic_pairs)
            ]
            pairs += self._extra
            self._pairs = pairs
        return self._pairs

    @property
    def feature_dim(self) -> int:
        """Feature width C shared by all pairs (ValueError when pairs disagree or there are none)."""
        pairs = self.all_pairs()
        if not pairs:
            raise InputError("CrossPoseDataModule: no training pairs; give `pairs`, `synthetic_pairs` or add_pairs()")
        dims = {p.feature_dim for p in pairs}
        if len(dims) > 1:
            sources = {p.feature_dim: p.meta.get("source", "?") for p in pairs}
            raise InputError(
                f"CrossPoseDataModule: pairs have different feature widths {sorted(dims)} (e.g. {sources}); "
                "extract all pairs with the same backbone"
            )
        return dims.pop()

    def setup(self, stage: str | None = None) -> None:
        pairs = self.all_pairs()
        _ = self.feature_dim
        common = dict(num_points=self.num_points, rotation=self.rotation, up_axis=self.up_axis,
                      translation_std=self.translation_std, scene_rotation=self.scene_rotation)
        train_only = dict(feature_dropout=self.feature_dropout, feature_noise=self.feature_noise,
                          view_augment=self.view_augment, scale_augment=self.scale_augment)
        self.train_set = CrossPoseDataset(pairs, self.steps * self.batch_size, seed=self.seed, **common, **train_only)
        # validation and test draws use other seed streams than training (and than each other): held-out transforms
        self.val_set = CrossPoseDataset(pairs, self.val_transforms * len(pairs), seed=self.seed + 10_000_019, **common)
        self.test_set = CrossPoseDataset(pairs, self.val_transforms * len(pairs), seed=self.seed + 20_000_003, **common)

    def train_dataloader(self) -> DataLoader:
        if self.train_set is None:
            self.setup("fit")
        return ResumableDataLoader(self.train_set, batch_size=self.batch_size, num_workers=self.num_workers,
                                   persistent_workers=self.num_workers > 0)

    def val_dataloader(self) -> DataLoader:
        if self.val_set is None:
            self.setup("validate")
        return DataLoader(self.val_set, batch_size=self.batch_size, shuffle=False, num_workers=self.num_workers)

    def test_dataloader(self) -> DataLoader:
        if self.test_set is None:
            self.setup("test")
        return DataLoader(self.test_set, batch_size=self.batch_size, shuffle=False, num_workers=self.num_workers)
