"""Cross-pose model training: data (:mod:`~semcorr.model.data`), synthetic pairs
(:mod:`~semcorr.model.synthetic`), losses (:mod:`~semcorr.model.losses`) and the Lightning module
(:mod:`~semcorr.model.module`). Names are imported on first use to keep ``import semcorr.model`` cheap."""

from __future__ import annotations

import importlib

_EXPORTS = {
    "TrainingPair": "semcorr.model.data",
    "save_pair": "semcorr.model.data",
    "load_pair": "semcorr.model.data",
    "CrossPoseDataModule": "semcorr.model.data",
    "CrossPoseDataset": "semcorr.model.data",
    "make_synthetic_pair": "semcorr.model.synthetic",
    "cross_pose_losses": "semcorr.model.losses",
    "CrossPoseModule": "semcorr.model.module",
}


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'semcorr.model' has no attribute {name!r}")


__all__ = sorted(_EXPORTS)
