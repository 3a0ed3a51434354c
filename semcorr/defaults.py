"""Project-wide defaults, by registry name (never by import of a concrete plugin)."""

#: the offline pretrained backbone every command and config uses unless told otherwise
DEFAULT_BACKBONE = "dinov2_vits14"
DEFAULT_MODEL = "semcorr"
DEFAULT_ROI_ESTIMATOR = "closest_contact"
DEFAULT_TRACKER = "ground_truth"
#: rounds of re-estimating a novel scene's regions of interaction at the predicted pose
#: (semcorr.inference.reestimate_regions); off by default: on simulated Mug-Pour it was neutral for the
#: geometry-only model and hurt the feature model (see the README)
DEFAULT_REESTIMATE = 0
