"""Project-wide defaults, by registry name (never by import of a concrete plugin)."""

import math

from semcorr.errors import InputError

#: the offline pretrained backbone every command and config uses unless told otherwise
DEFAULT_BACKBONE = "dinov2_vits14"
DEFAULT_MODEL = "semcorr"
DEFAULT_ROI_ESTIMATOR = "closest_contact"
DEFAULT_TRACKER = "ground_truth"
#: the contact threshold ``d_thres`` of the regions of interaction (eq 3), metres: points within it of the
#: demonstration's closest point pair form the region. The paper found larger thresholds better with its
#: semantic features (Fig. 5 right); `semcorr bench --d-thres` measures it here (docs/contact-threshold.md)
DEFAULT_D_THRES = 0.03
#: rounds of re-estimating a novel scene's regions of interaction at the predicted pose
#: (semcorr.inference.reestimate_regions), by the model's input: on simulated Mug-Pour it raised the
#: geometry-only model's success and lowered the feature model's (docs/reestimation.md). Both were measured with the
#: default `affcorrs` regions; after the 3-D `registration` matcher, 0 rounds did better (docs/part-matchers.md)
DEFAULT_REESTIMATE_GEOMETRY = 4
DEFAULT_REESTIMATE_FEATURES = 0
#: test-time yaw augmentation (CrossPoseModule.predict_transform ``yaws``): each prediction is also made with both
#: clouds turned about the up axis in this many steps of 360°/N, and the estimates are merged (1 = off). On
#: simulated 1-shot Mug-Pour, 8 raised the whole-object model on 5 of 5 seeds (78 → 83 %) and the feature model
#: on 4 of 5, and left TAX-Pose and the geometry-only region model level on average (docs/test-time-yaws.md)
DEFAULT_TEST_YAWS = 8
#: the collision-free refinement's contact radius (semcorr.refine.RefineSettings), metres: how deep behind the
#: manipulandum's observed surface a manipulator point still counts as inside it. A single view makes a thin wall
#: look solid that deep, so nested objects are lifted out (docs/stack.md); the flags accept (0, MAX] metres
DEFAULT_REFINE_CONTACT_RADIUS = 0.02
MAX_REFINE_CONTACT_RADIUS = 0.1


def refine_contact_radius_ok(value: float) -> bool:
    """Whether ``value`` (metres) is a contact radius the ``--refine-contact-radius`` flags accept (NaN is not)."""
    return 0.0 < value <= MAX_REFINE_CONTACT_RADIUS


#: the ``--yaws`` help of every command that predicts
YAWS_HELP = ("test-time augmentation: also predict with both clouds turned about the up axis in K steps of 360°/K and "
             f"merge the K estimates (1 = off; default {DEFAULT_TEST_YAWS})")
#: probability of the training-time view (back-face culling) augmentation per object and sample
#: (semcorr.model.data.CrossPoseDataset): one demo view stands in for the other sides a novel camera sees;
#: on simulated Mug-Pour it doubled the success of oracle regions (docs/model-input.md)
DEFAULT_VIEW_AUGMENT = 0.5
#: how CrossPoseModule yaws its normalised frame about the up direction: "none" keeps the input's yaw (the
#: paper's); "layout" turns the manipulator's centroid onto +x from the manipulandum's (docs/layout-yaw-frame.md)
YAW_FRAMES = ("none", "layout")
DEFAULT_YAW_FRAME = YAW_FRAMES[0]
#: which clouds a cross-pose model is trained and run on: the regions of interaction (the paper's method), the
#: whole objects (as TAX-Pose does), or the whole objects with the region of interaction as a per-point cue (one
#: more feature channel: 1 on the region's points, 0 elsewhere; semcorr.perception.cue, docs/region-cue.md)
OBJECTS = ("region", "whole", "cue")
#: re-estimation rounds of a region-cue model: none (every round is another pass over the whole objects, five
#: times the cost of a prediction; rounds on the cue are unmeasured)
DEFAULT_REESTIMATE_CUE = 0


def check_objects(objects: str, what: str) -> str:
    """``objects`` when it is one of :data:`OBJECTS`, else ``ValueError`` naming ``what`` (the caller)."""
    if objects not in OBJECTS:
        raise ValueError(f"{what}: objects must be one of {OBJECTS}, got {objects!r}")
    return objects


def check_yaw_frame(yaw_frame: str, what: str) -> str:
    """``yaw_frame`` when it is one of :data:`YAW_FRAMES`, else ``ValueError`` naming ``what`` (the caller)."""
    if yaw_frame not in YAW_FRAMES:
        raise ValueError(f"{what}: yaw_frame must be one of {YAW_FRAMES}, got {yaw_frame!r}")
    return yaw_frame


def first_regions(objects: str, requested: str | None = None) -> str:
    """The first regions a model trained on ``objects`` gets on a novel scene: ``requested`` (``"matcher"``,
    ``"oracle"`` or ``"whole"``) when given, else the part matcher's for a region or region-cue model and the
    whole objects for a whole-object model. A whole-object model given anything but the whole objects is a ``ValueError``."""
    if objects == "whole" and requested not in (None, "whole"):
        raise ValueError(f"--novel-roi {requested} gives regions of interaction, but a model trained on the whole "
                         "objects (objects: whole) must be given the whole objects; drop --novel-roi")
    return requested or ("whole" if objects == "whole" else "matcher")


def reestimate_rounds(model_features: bool, requested: int | None = None, objects: str = "region") -> int:
    """Re-estimation rounds: ``requested`` when given, else the default for a model that does (True) or does
    not see point features; none for a model trained on the whole objects (it has no regions to narrow), and
    :data:`DEFAULT_REESTIMATE_CUE` for a region-cue model."""
    if requested is not None:
        return requested
    if objects == "whole":
        return 0
    if objects == "cue":
        return DEFAULT_REESTIMATE_CUE
    return DEFAULT_REESTIMATE_FEATURES if model_features else DEFAULT_REESTIMATE_GEOMETRY


def check_yaws(yaws: int, what: str) -> int:
    """``yaws`` when it is an integer ≥ 1, else :class:`InputError` (a ``ValueError``) naming ``what`` (the flag
    or field)."""
    if isinstance(yaws, bool) or int(yaws) != yaws or yaws < 1:
        raise InputError(f"{what} must be an integer >= 1 (1 = no test-time yaw augmentation), got {yaws!r}")
    return int(yaws)


def check_prediction_flags(reestimate: int | None, yaws: int, d_thres: float) -> None:
    """The command-line flags every predicting command shares (``--reestimate``, ``--yaws``, ``--d-thres``):
    :class:`InputError` naming the flag when one is out of range."""
    if reestimate is not None and reestimate < 0:
        raise InputError(f"--reestimate must be >= 0, got {reestimate}")
    check_yaws(yaws, "--yaws")
    if not (math.isfinite(d_thres) and d_thres > 0):
        raise InputError(f"--d-thres must be a positive distance in metres (e.g. 0.06 for 6 cm), got {d_thres}")
