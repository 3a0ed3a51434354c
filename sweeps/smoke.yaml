# A one-minute study on synthetic pairs (2 CPU cores), for trying `semcorr sweep` and for the tests:
#   semcorr sweep sweeps/smoke.yaml
# The objective is a validation metric of `semcorr fit` (configs/smoke.yaml, shortened): the median distance in mm
# between A's centroid moved by the predicted and by the true cross-pose, on held-out random transforms.
study: smoke
trials: 6
objective:
  kind: fit
  metric: val/trans_err_mm_median
  direction: minimize
base:
  configs: [../configs/smoke.yaml]        # relative to this file
  settings:
    data: {steps: 20, val_transforms: 4}
    trainer: {val_check_interval: 10, log_every_n_steps: 5}   # a validation (a reported value) every 10 steps
space:
  model.lr: {low: 1.0e-4, high: 3.0e-2, log: true}
  model.lambda_cons: {low: 0.1, high: 10.0, log: true}
sampler: {name: tpe, seed: 0, n_startup_trials: 3}
pruner: {name: median, n_startup_trials: 2}
