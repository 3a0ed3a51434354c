# The loss weights of eq 12 (λ_disp, λ_corr, λ_cons) for our model with semantic features (`semcorr`), tuned on
# Mug-Pour success on validation pairs (new scenes of training-family pairs no seed trains on).
#   semcorr sweep sweeps/loss_weights.yaml                 # ~4 h on 2 CPU cores (docs/sweeps.md)
# The first trial is the defaults (1, 1, 1). A trial whose first seed scores below the median of the trials so
# far stops there. Once tuned, the held-out check on the test pairs, beside the defaults:
#   semcorr bench mug-pour --shots 1 --seeds 5 --methods semcorr --config runs/sweep-loss_weights/best.yaml \
#     --out runs/bench-loss_weights
study: loss_weights
trials: 20
objective:
  kind: success
  bench: mug-pour --shots 1 --seeds 2 --methods semcorr
  validation_pairs: 8
space:
  model.lambda_disp: {low: 0.1, high: 10.0, log: true}
  model.lambda_corr: {low: 0.1, high: 10.0, log: true}
  model.lambda_cons: {low: 0.1, high: 10.0, log: true}
enqueue:
  - {model.lambda_disp: 1.0, model.lambda_corr: 1.0, model.lambda_cons: 1.0}
sampler: {name: tpe, seed: 0, n_startup_trials: 8, multivariate: true}
pruner: {name: median, n_startup_trials: 4}
