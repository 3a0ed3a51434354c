"""Loading a trained :class:`~semcorr.model.module.CrossPoseModule` from a checkpoint, with clear errors.

:func:`load_module` reads the file once, checks what it holds and only then builds the module, so every
way a file can be unusable is one :class:`~semcorr.errors.CheckpointError` naming the file, what is wrong
and how to fix it, instead of a PyTorch or Lightning traceback:

* missing, a folder, unreadable, empty;
* truncated or not a PyTorch file at all (random bytes, a text file, a half-copied checkpoint);
* a PyTorch file that is not a Lightning checkpoint (e.g. a bare ``state_dict``);
* a Lightning checkpoint without ``hyper_parameters`` (not written by semcorr);
* a checkpoint of another model class (hyper-parameters or weights that are not a ``CrossPoseModule``'s);
* weights that do not fit the model the hyper-parameters describe, or that are NaN/inf (a diverged run).

Only plain tensors and values are unpickled (``torch.load(weights_only=True)``): a checkpoint is data, and
a file from elsewhere cannot run code when it is loaded.
"""

from __future__ import annotations

import contextlib
import inspect
import io
import os
import pickle
from pathlib import Path
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

from semcorr.errors import CheckpointError, SemcorrError

if TYPE_CHECKING:
    from semcorr.model.module import CrossPoseModule
    from semcorr.model.predictor import CrossPosePredictor

#: what a user can do about an unusable checkpoint
FIX = "give the model.ckpt or last.ckpt of a `semcorr fit` run, or retrain"
#: keys LightningCLI adds to the hyper-parameters next to the module's own init arguments
_CLI_KEYS = frozenset({"_instantiator", "_class_path"})
#: the class whose checkpoints semcorr reads (named in the errors, whichever class is built from them)
MODULE_CLASS = "CrossPoseModule"


def _fail(path: Path, what: str, fix: str = FIX) -> CheckpointError:
    return CheckpointError(f"checkpoint {path}: {what}; {fix}")


def read_checkpoint(path: str | os.PathLike[str], map_location: Any = "cpu") -> dict[str, Any]:
    """The checkpoint dictionary in ``path`` (plain tensors and values only), checked to be a semcorr
    Lightning checkpoint; raises :class:`CheckpointError` otherwise. Does not build the module."""
    path = Path(path)
    data = _read_bytes(path)
    return _check_dict(path, _unpickle(path, data, map_location))


def load_module(path: str | os.PathLike[str], map_location: Any = "cpu") -> CrossPoseModule:
    """The :class:`~semcorr.model.module.CrossPoseModule` saved in ``path`` (by ``semcorr fit``,
    ``semcorr demo`` or ``Trainer.save_checkpoint``), on ``map_location``, in eval mode: the Lightning
    module, to train on or test. To predict, :func:`load_predictor` is lighter.

    Raises :class:`~semcorr.errors.CheckpointError` (one line: the file, what is wrong, how to fix it) for
    a file that is missing, empty, truncated, not a PyTorch file, not a Lightning checkpoint, has no
    hyper-parameters, belongs to another model class, or holds weights that do not fit or are not finite.
    """
    from semcorr.model.module import CrossPoseModule

    path = Path(path)
    data = _read_bytes(path)
    ckpt = _check_dict(path, _unpickle(path, data, map_location))
    _check_model_class(path, ckpt, CrossPoseModule)
    _check_finite(path, ckpt["state_dict"])
    with _build_errors(path):
        module = CrossPoseModule.load_from_checkpoint(io.BytesIO(data), map_location=map_location)
    module.eval()
    return module


def load_predictor(path: str | os.PathLike[str], map_location: Any = "cpu") -> CrossPosePredictor:
    """The trained model in ``path`` as a :class:`~semcorr.model.predictor.CrossPosePredictor` (the same
    hyper-parameters, weights and ``predict_transform`` as :func:`load_module`'s module, without Lightning
    or its imports), on ``map_location``, in eval mode, gradients off. The same checks and errors as
    :func:`load_module`."""
    from semcorr.model.predictor import CrossPosePredictor

    path = Path(path)
    ckpt = read_checkpoint(path, map_location)
    _check_model_class(path, ckpt, CrossPosePredictor)
    _check_finite(path, ckpt["state_dict"])
    hp = {k: v for k, v in ckpt["hyper_parameters"].items() if k not in _CLI_KEYS}
    with _build_errors(path):
        predictor = CrossPosePredictor(**hp)
        predictor.load_state_dict(ckpt["state_dict"], strict=True)
    predictor.to(map_location).eval().requires_grad_(False)
    return predictor


@contextlib.contextmanager
def _build_errors(path: Path) -> Iterator[None]:
    """Turn the ways a checked checkpoint can still fail to build its model into :class:`CheckpointError`."""
    from semcorr.registry import PluginError

    try:
        yield
    except PluginError as exc:  # e.g. the model plugin it names is not installed
        raise _fail(path, f"cannot rebuild its model: {str(exc).rstrip('.')}",
                    "install the plugin it was trained with, or retrain") from exc
    except RuntimeError as exc:  # load_state_dict: missing / unexpected / differently shaped weights
        detail = " ".join(str(exc).split())[:240].rstrip(".")
        raise _fail(path, f"its weights do not fit the model its hyper-parameters describe ({detail})") from exc
    except (SemcorrError, TypeError, ValueError, KeyError) as exc:  # the init refused the saved hyper-parameters
        what = str(exc) if isinstance(exc, SemcorrError) else f"{type(exc).__name__}: {exc}"
        raise _fail(path, f"its hyper-parameters do not build a CrossPoseModule ({what.rstrip('.')})") from exc


# ------------------------------------------------------------------------------------------ stages
def check_file(path: str | os.PathLike[str]) -> Path:
    """``path`` when it is a non-empty readable file, else :class:`CheckpointError`: the cheap part of
    :func:`load_module`, for a command to check its arguments before any slow work."""
    path = Path(path)
    if not path.exists():
        raise _fail(path, "no such file", "check the path (" + FIX + ")")
    if path.is_dir():
        raise _fail(path, "is a folder, not a checkpoint file",
                    "give the .ckpt file inside it (a `semcorr fit` run keeps model.ckpt / last.ckpt)")
    if not os.access(path, os.R_OK):
        raise _fail(path, "cannot be read (permission denied)", "check its permissions")
    if path.stat().st_size == 0:
        raise _fail(path, "the file is empty (0 bytes: an interrupted copy or save)")
    return path


def _read_bytes(path: Path) -> bytes:
    check_file(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise _fail(path, f"cannot be read ({exc.strerror or exc})", "check its permissions") from exc
    if not data:
        raise _fail(path, "the file is empty (0 bytes: an interrupted copy or save)")
    return data


def _unpickle(path: Path, data: bytes, map_location: Any) -> Any:
    import torch

    is_zip = data[:4] == b"PK\x03\x04"  # what torch.save writes (a zip archive)
    try:
        return torch.load(io.BytesIO(data), map_location=map_location, weights_only=True)
    except Exception as exc:  # zip reader, EOF, unpickling, bad magic number, …: torch raises many kinds
        if not is_zip:
            raise _fail(path, f"truncated or not a PyTorch file ({len(data)} bytes that do not start like one: "
                        f"{data[:8]!r})") from exc
        if isinstance(exc, pickle.UnpicklingError) and "weights only" in str(exc).lower():
            raise _fail(path, "holds Python objects other than tensors and plain values, which semcorr does not "
                        "unpickle (not a checkpoint written by semcorr)") from exc
        raise _fail(path, f"truncated or not a PyTorch file ({len(data)} bytes; {_first_sentence(exc)})") from exc


def _first_sentence(exc: BaseException, limit: int = 200) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text.split(". ")[0].rstrip(".")[:limit]


def _check_dict(path: Path, ckpt: Any) -> dict[str, Any]:
    if not isinstance(ckpt, dict):
        raise _fail(path, f"not a Lightning checkpoint: it holds a {type(ckpt).__name__}, not a checkpoint dictionary")
    if "state_dict" not in ckpt:
        looks_bare = ckpt and all(isinstance(k, str) for k in ckpt) and _is_tensor_dict(ckpt)
        what = ("a bare state_dict (weights without hyper-parameters)" if looks_bare
                else "no state_dict")
        raise _fail(path, f"not a Lightning checkpoint: {what}")
    if "pytorch-lightning_version" not in ckpt:
        raise _fail(path, "not a Lightning checkpoint: no pytorch-lightning_version")
    if not isinstance(ckpt["state_dict"], dict) or not _is_tensor_dict(ckpt["state_dict"]):
        raise _fail(path, "its state_dict is not a dictionary of tensors")
    hp = ckpt.get("hyper_parameters")
    if hp is None:
        raise _fail(path, "not a semcorr checkpoint: no hyper_parameters (the module did not save them)")
    if not isinstance(hp, dict):
        raise _fail(path, f"not a semcorr checkpoint: hyper_parameters is a {type(hp).__name__}, not a dictionary")
    return ckpt


def _is_tensor_dict(d: dict) -> bool:
    import torch

    return all(isinstance(v, torch.Tensor) for v in d.values())


def _check_model_class(path: Path, ckpt: dict[str, Any], cls: type) -> None:
    """``ckpt`` was written by a :data:`MODULE_CLASS`: no foreign class path, no hyper-parameter that is not an
    init argument of ``cls`` (that class or :class:`~semcorr.model.predictor.CrossPosePredictor`, whose
    arguments are the same), only ``model.*`` weights (and the descriptors' projection)."""
    hp = ckpt["hyper_parameters"]
    known = set(inspect.signature(cls.__init__).parameters) - {"self"}
    class_path = hp.get("_class_path")
    if isinstance(class_path, str) and class_path.rsplit(".", 1)[-1] != MODULE_CLASS:
        raise _fail(path, f"written by another model class ({class_path}), not {MODULE_CLASS}")
    unknown = sorted(str(k) for k in hp if k not in known and k not in _CLI_KEYS)
    if unknown:
        shown = ", ".join(unknown[:5]) + (f" and {len(unknown) - 5} more" if len(unknown) > 5 else "")
        raise _fail(path, f"written by another model class: its hyper-parameters {shown} are not {MODULE_CLASS}'s")
    from semcorr.model.predictor import FEATURE_PROJECTION_BUFFERS

    foreign = sorted(k for k in ckpt["state_dict"]
                     if not str(k).startswith("model.") and k not in FEATURE_PROJECTION_BUFFERS)
    if foreign or not ckpt["state_dict"]:
        what = f"weights {', '.join(map(str, foreign[:3]))} are not" if foreign else "no weights are"
        raise _fail(path, f"written by another model class: {what} those of a {MODULE_CLASS} (model.*)")


def _check_finite(path: Path, state_dict: dict[str, Any]) -> None:
    import torch

    for name, t in state_dict.items():
        if t.is_floating_point() and not bool(torch.isfinite(t).all()):
            raise _fail(path, f"weight {name} holds NaN or inf (the training diverged)",
                        "retrain (e.g. with a lower learning rate), or use an earlier checkpoint of the run")


__all__ = ["FIX", "check_file", "load_module", "load_predictor", "read_checkpoint"]
