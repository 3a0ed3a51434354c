"""The benchmarked methods (model plugin, feature input, whole objects or regions) and the data and model
profiles of ``semcorr bench TASK``: what every task's bench runs, the same for every task."""

from __future__ import annotations

from dataclasses import dataclass, field

from semcorr.bench.oneshot import model_is_se3_equivariant
from semcorr.defaults import DEFAULT_BACKBONE, DEFAULT_VIEW_AUGMENT, DEFAULT_YAW_FRAME

#: bumped when a change makes earlier per-seed results stale (resuming never mixes them in)
BENCH_VERSION = 2


@dataclass(frozen=True)
class Method:
    """A benchmarked method: a model plugin, whether it gets the backbone's features, and whether it sees
    the whole objects (as TAX-Pose does: no region of interaction in training, no part matcher and no
    region re-estimation on the test pairs) instead of the regions of interaction, or (``region_cue``) the whole
    objects with the regions of interaction as a per-point cue channel (a part matcher's on the test pairs).
    ``model_kwargs``: the model's arguments this method sets over the profile's (two methods of one model that
    differ in them, e.g. which objects it turns into their own frames)."""

    model: str
    features: bool
    label: str
    whole_objects: bool = False
    region_cue: bool = False
    model_kwargs: dict = field(default_factory=dict)

    @property
    def objects(self) -> str:
        """The model's input kind (``semcorr.defaults.OBJECTS``)."""
        return "whole" if self.whole_objects else "cue" if self.region_cue else "region"

    @property
    def se3_equivariant(self) -> bool:
        """Whether the model follows rigid motions of its inputs by construction: trained without rotation
        augmentation, predicted without test-time yaws."""
        return model_is_se3_equivariant(self.model)


METHODS: dict[str, Method] = {
    "semcorr": Method("semcorr", True, "Ours (semantic)"),
    "semcorr-nosem": Method("semcorr", False, "Ours, no semantic features"),
    "taxpose": Method("taxpose", False, "TAX-Pose (whole objects)", whole_objects=True),
    "taxpose-roi": Method("taxpose", False, "TAX-Pose model on our regions of interaction"),
    "semcorr-whole": Method("semcorr", False, "Our model, geometry only, on the whole objects", whole_objects=True),
    "semcorr-whole-sem": Method("semcorr", True, "Our model with semantic features, on the whole objects",
                                whole_objects=True),
    "semcorr-cue": Method("semcorr", True, "Our model with semantic features, on the whole objects with the region "
                                           "as a cue", region_cue=True),
    "semcorr-cue-nosem": Method("semcorr", False, "Our model, geometry only, on the whole objects with the region as "
                                                  "a cue", region_cue=True),
    "semcorr-vn": Method("semcorr_vn", True, "Equivariant model (Vector Neurons), semantic, on the regions"),
    "semcorr-vn-nosem": Method("semcorr_vn", False, "Equivariant model (Vector Neurons), geometry only, on the "
                                                    "regions"),
    "semcorr-vn-whole": Method("semcorr_vn", False, "Equivariant model (Vector Neurons), geometry only, on the whole "
                                                    "objects", whole_objects=True),
    "semcorr-rev-whole": Method("semcorr_rev", False, "Our model, geometry only, on the whole objects, A turned into "
                                                      "its revolution frame", whole_objects=True),
    "semcorr-rev-whole-sem": Method("semcorr_rev", True, "Our model with semantic features, on the whole objects, A "
                                                         "turned into its revolution frame", whole_objects=True),
    # for a manipulandum that is itself a vessel with a handle (Mug-Pour's second mug; not a rack)
    "semcorr-rev-ab-whole": Method("semcorr_rev", False, "Our model, geometry only, on the whole objects, A and B "
                                                         "each turned into its revolution frame", whole_objects=True,
                                   model_kwargs={"b_frame": "revolution"}),
}


@dataclass
class Profile:
    """Data and model sizes. Lengths in metres."""

    backbone: str = DEFAULT_BACKBONE
    backbone_kwargs: dict = field(default_factory=dict)
    #: the image the feature methods' backbone runs on: "rgb" (the colour frame, the paper's), "shaded" (the
    #: view's depth shaded, no texture: the shaded_depth backbone around ``backbone``) or "rgb+shaded" (both,
    #: side by side) or "rgb-mean" (the colour frame, descriptors averaged over it and 8 photometric copies: the
    #: photometric_mean backbone around ``backbone``). The part matcher keeps its own backbone.
    feature_image: str = "rgb"
    #: the feature methods' models see each object's descriptors projected onto their k principal directions on
    #: the training pairs (CrossPoseModule feature_pca; 0 = all of them, the paper's)
    feature_pca: int = 0
    #: the feature methods' training pairs also hold their descriptors in K photometric copies of the
    #: demonstration's image, one of the K + 1 drawn per sample (training_pair feature_copies; 0 = off)
    feature_copies: int = 0
    #: the feature methods' training samples: each point's descriptor turned by noise of this norm (its own norm
    #: kept; CrossPoseDataset.feature_noise; 0 = off) and, with this probability, all of a sample's descriptors
    #: zeroed (CrossPoseDataset.feature_dropout; 0 = off)
    feature_noise: float = 0.0
    feature_dropout: float = 0.0
    part_matcher: str = "affcorrs"
    part_matcher_kwargs: dict = field(default_factory=dict)
    #: objects per family in the task's pools (``Task.pairs``' ``n_objects``; "n_mugs" in the training key, its
    #: name from when every task was a mug task, kept so the records stay valid)
    n_objects: int = 5
    n_train_pairs: int = 25
    n_test_pairs: int = 25
    steps: int = 1000
    batch_size: int = 8
    num_points: int = 256
    lr: float = 1e-4
    #: training-time view augmentation (CrossPoseDataset.view_augment)
    view_augment: float = DEFAULT_VIEW_AUGMENT
    #: training-time scale augmentation of the whole scene (CrossPoseDataset.scale_augment; 0 = off)
    scale_augment: float = 0.0
    #: how every model's normalised input frame is yawed (CrossPoseModule.yaw_frame; "none" = the paper's)
    yaw_frame: str = DEFAULT_YAW_FRAME
    #: the loss weights that differ from CrossPoseModule's defaults (lambda_disp, lambda_corr, lambda_cons; eq 12),
    #: e.g. from `--config` (a sweep's best.yaml); empty = the defaults
    loss_weights: dict = field(default_factory=dict)
    #: the CPU profile (see OneShotConfig); taxpose sized to train at a similar speed
    model_kwargs: dict = field(default_factory=lambda: {
        "semcorr": {"emb_dim": 128, "ff_dim": 256},
        #: measured on the 2-core CPU (loaded): 1.46× the ms/step of semcorr's profile
        "taxpose": {"emb_dim": 128, "edge_widths": [32, 32, 64], "k": 10, "ff_dim": 256},
        #: the plugin's defaults are its CPU profile (docs/equivariant-model.md); the invariant frame named, so the
        #: checkpoints of the per-point frames (the first version) are not reused
        "semcorr_vn": {"invariant_frame": "object"},
        #: the inner model: semcorr's CPU profile, taking A in its frame as given (A's frame origin on the axis,
        #: not the centroid of the points in view); the frame searched fast in training; at prediction the inner
        #: model gets the training pair's A in its frame, carried over by the view's frame, the template's frame
        #: from its view and its demonstration's interaction frame together (a prediction-only argument: the
        #: checkpoints trained without it are reused); the pose carried over where the template meets B, or at the
        #: frame's origin where its view shows no contact; of several templates the one whose pose the others' lie
        #: nearest (both prediction-only too: docs/equivariant-model.md); a new view's handle found from one
        #: percent of its points, a hidden one guessed behind the outer wall in view (prediction-only, the view's
        #: frame alone: the templates keep the frames their training saw)
        "semcorr_rev": {"inner": "semcorr", "position": "frame", "train_search": "fast", "a_input": "template",
                        "template_frame": "views", "anchor": "contact", "template_choice": "consensus",
                        "view_handle_fraction": 0.01, "view_hidden_guess": "near_wall",
                        "inner_kwargs": {"emb_dim": 128, "ff_dim": 256, "centre_a": False}},
    })

    def model_backbone(self) -> tuple[str, dict]:
        """(registry name, kwargs) of the backbone whose features the feature methods get (``feature_image``)."""
        if self.feature_image == "rgb":
            return self.backbone, dict(self.backbone_kwargs)
        if self.feature_image == "rgb-mean":
            return PHOTOMETRIC_MEAN_BACKBONE, {"backbone": self.backbone, **(
                {"backbone_kwargs": dict(self.backbone_kwargs)} if self.backbone_kwargs else {})}
        return SHADED_BACKBONE, {"backbone": self.backbone, "image": self.feature_image,
                                 **({"backbone_kwargs": dict(self.backbone_kwargs)} if self.backbone_kwargs else {})}


#: the noise of demonstration i is drawn from seed DEPTH_NOISE_SEED + i, of test scene j from DEPTH_NOISE_SEED + 1000 + j
DEPTH_NOISE_SEED = 7_000_000

#: what --feature-image shaded|rgb+shaded wraps the profile's backbone in (a registry name)
SHADED_BACKBONE = "shaded_depth"
#: what --feature-image rgb-mean wraps the profile's backbone in: its descriptors averaged over the image and
#: 8 photometric copies of it (a registry name)
PHOTOMETRIC_MEAN_BACKBONE = "photometric_mean"
FEATURE_IMAGES = ("rgb", "shaded", "rgb+shaded", "rgb-mean")

PROFILES: dict[str, Profile] = {
    "cpu": Profile(),
    "smoke": Profile(
        backbone="tiny_test", part_matcher="nearest_neighbor", part_matcher_kwargs={"backbone": "tiny_test"},
        n_objects=2, n_train_pairs=2, n_test_pairs=2, steps=3, batch_size=2, num_points=64,
        model_kwargs={"semcorr": {"emb_dim": 32, "ff_dim": 64},
                      "taxpose": {"emb_dim": 32, "edge_widths": [16, 16, 32], "k": 8, "ff_dim": 64},
                      "semcorr_vn": {"emb_dim": 16, "vn_widths": [4, 8], "edge_k": 8, "edge_pool": 64, "ff_dim": 32,
                                     "residual_channels": 4},
                      "semcorr_rev": {"inner": "semcorr", "position": "frame", "train_search": "fast", "levels": 4,
                                      "a_input": "template", "template_frame": "views",
                                      "inner_kwargs": {"emb_dim": 32, "ff_dim": 64, "centre_a": False}}}),
}
