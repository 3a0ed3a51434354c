# The paper's Fig. 5 (right): success against the contact threshold d_thres of the regions of interaction (eq 3),
# with semantic features (`semcorr`, the objective) and without (`semcorr-nosem`, recorded beside it).
#   semcorr sweep sweeps/contact_threshold.yaml            # ~4 h on 2 CPU cores (docs/sweeps.md)
# Each trial trains both methods on one demonstration for each of 2 seeds (the bench's training pairs of those
# seeds) and measures Mug-Pour success on 8 validation pairs: new scenes of training-family pairs no seed trains
# on, never the benchmark's test pairs. Quasi-random (Sobol) thresholds cover the log range evenly, so the
# picture success_vs_threshold.png has points across it; the first trial is the default, 3 cm.
study: contact_threshold
trials: 8
objective:
  kind: success
  bench: mug-pour --shots 1 --seeds 2 --methods semcorr,semcorr-nosem
  validation_pairs: 8
space:
  data.roi_kwargs.d_thres: {low: 0.01, high: 0.10, log: true}
enqueue:
  - {data.roi_kwargs.d_thres: 0.03}
sampler: {name: qmc, seed: 0, scramble: true}
pruner: none           # every threshold gets all its seeds and both methods (a full curve)
