"""Project-wide defaults, by registry name (never by import of a concrete plugin)."""

#: the offline pretrained backbone every command and config uses unless told otherwise
DEFAULT_BACKBONE = "dinov2_vits14"
DEFAULT_MODEL = "semcorr"
DEFAULT_ROI_ESTIMATOR = "closest_contact"
DEFAULT_TRACKER = "ground_truth"
