"""Project-wide defaults, by registry name (never by import of a concrete plugin)."""

#: the offline pretrained backbone every command and config uses unless told otherwise
DEFAULT_BACKBONE = "dinov2_vits14"
DEFAULT_MODEL = "semcorr"
DEFAULT_ROI_ESTIMATOR = "closest_contact"
DEFAULT_TRACKER = "ground_truth"
#: rounds of re-estimating a novel scene's regions of interaction at the predicted pose
#: (semcorr.inference.reestimate_regions), by the model's input: on simulated Mug-Pour it raised the
#: geometry-only model's success and lowered the feature model's (see the README)
DEFAULT_REESTIMATE_GEOMETRY = 4
DEFAULT_REESTIMATE_FEATURES = 0
#: probability of the training-time view (back-face culling) augmentation per object and sample
#: (semcorr.model.data.CrossPoseDataset): one demo view stands in for the other sides a novel camera sees;
#: on simulated Mug-Pour it doubled the success of oracle regions (see the README)
DEFAULT_VIEW_AUGMENT = 0.5
#: which clouds a cross-pose model is trained and run on: the regions of interaction (the paper's method) or
#: the whole objects (as TAX-Pose does)
OBJECTS = ("region", "whole")


def reestimate_rounds(model_features: bool, requested: int | None = None, objects: str = "region") -> int:
    """Re-estimation rounds: ``requested`` when given, else the default for a model that does (True) or does
    not see point features; none for a model trained on the whole objects (it has no regions to narrow)."""
    if requested is not None:
        return requested
    if objects == "whole":
        return 0
    return DEFAULT_REESTIMATE_FEATURES if model_features else DEFAULT_REESTIMATE_GEOMETRY
