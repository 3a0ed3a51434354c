# A one-minute end-to-end training run on synthetic pairs (no demonstrations needed):
#   semcorr fit --config configs/smoke.yaml
# Their features are made up, so no backbone is used (--plugin is refused here).
seed_everything: 0
model:
  model: semcorr
  model_kwargs:
    emb_dim: 64
    ff_dim: 128
  lr: 0.001
data:
  synthetic_pairs: 2
  synthetic_feature_dim: 16
  num_points: 128
  batch_size: 4
  steps: 40
  val_transforms: 8
trainer:
  accelerator: auto
  devices: 1
  log_every_n_steps: 10
