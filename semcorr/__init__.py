"""semcorr: semantic cross-pose correspondence from one or a few RGB-D demonstrations.

The plugin factories are available at the top level (``semcorr.create_backbone("dinov2_vits14")``,
``semcorr.list_models()``); they are imported on first use so ``import semcorr`` stays cheap.
"""

from __future__ import annotations

__version__ = "0.1.0"

_REGISTRY_EXPORTS = {
    "register",
    "create_backbone",
    "list_backbones",
    "create_roi_estimator",
    "list_roi_estimators",
    "create_part_matcher",
    "list_part_matchers",
    "create_tracker",
    "list_trackers",
    "create_model",
    "list_models",
}


def __getattr__(name: str):
    if name in _REGISTRY_EXPORTS:
        from semcorr import registry

        return getattr(registry, name)
    raise AttributeError(f"module 'semcorr' has no attribute {name!r}")


__all__ = sorted(_REGISTRY_EXPORTS | {"__version__"})
