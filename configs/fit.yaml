# Train on recorded demonstrations (docs/data-format.md) with the paper's settings:
#   semcorr fit --config configs/fit.yaml --data.demos '[path/to/demo1, path/to/demo2]'
#   semcorr fit --config configs/fit.yaml --plugin dino_vits8 ...      # another feature backbone
# Simulated demonstrations to try it on: semcorr make-demos mug-pour --out demos/  (then '[demos/demo_000]').
# The run folder (--run_dir, default runs/fit-<time>) gets config.yaml, checkpoints/last.ckpt (every
# checkpoint.every_n_steps steps, at the end and on Ctrl-C/SIGTERM) and the W&B offline run; the same command
# into the same --run_dir resumes an interrupted run.
seed_everything: 0
model:
  model: semcorr            # or taxpose (the baseline)
  lr: 0.0001                # paper
  lambda_disp: 1.0          # eq 12
  lambda_corr: 1.0
  lambda_cons: 1.0
  # model_kwargs: {normals_k: 16}  # our model only: each point's surface normal (16 neighbours) as an input too
  # yaw_frame: layout       # the input's yaw fixed by the layout (A's centroid along +x from B's); default none
data:
  demos: []
  backbone: dinov2_vits14   # the offline default; --plugin NAME overrides
  roi_estimator: closest_contact
  roi_kwargs:
    d_thres: 0.03           # metres (eq 3)
  tracker: ground_truth     # or icp for real recordings without poses
  objects: region           # or whole: train (and predict) on the whole objects, as TAX-Pose does
  num_points: 512
  batch_size: 8
  steps: 1000               # paper
  rotation: arbitrary
  view_augment: 0.5         # back-face culling from a random second view (one demo view → other sides)
  scale_augment: 0.0        # > 0: scale the whole scene by 1/(1+A)–(1+A) (exact for a uniform scale); 0 = off
trainer:
  accelerator: auto
  devices: 1
