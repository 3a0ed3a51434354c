# Train on recorded demonstrations with the CPU profile of `semcorr demo` and the bench: the same method as
# configs/fit.yaml (the paper's settings) with a 128-wide model on 256 points per object, which trains 1000
# steps in minutes on 2 CPU cores (the paper's 512-wide model takes about 6 s a step there):
#   semcorr make-demos mug-pour --out demos
#   semcorr fit --config configs/fit-cpu.yaml --data.demos '[demos/demo_000]' --run_dir runs/fit-demos
# Everything else (run folder, checkpoints, resuming, --plugin) is as for configs/fit.yaml.
seed_everything: 0
model:
  model: semcorr            # or taxpose (the baseline)
  model_kwargs:             # the CPU profile (semcorr bench --profile cpu)
    emb_dim: 128
    ff_dim: 256
    # normals_k: 16         # our model only: each point's surface normal (16 neighbours) as an input too
  lr: 0.0001                # paper
  lambda_disp: 1.0          # eq 12
  lambda_corr: 1.0
  lambda_cons: 1.0
  # yaw_frame: layout       # the input's yaw fixed by the layout (A's centroid along +x from B's); default none
data:
  demos: []
  backbone: dinov2_vits14   # the offline default; --plugin NAME overrides
  roi_estimator: closest_contact
  roi_kwargs:
    d_thres: 0.03           # metres (eq 3)
  tracker: ground_truth     # or icp for real recordings without poses
  objects: region           # or whole: train (and predict) on the whole objects, as TAX-Pose does
  num_points: 256           # the CPU profile
  batch_size: 8
  steps: 1000               # paper
  rotation: arbitrary
  view_augment: 0.5         # back-face culling from a random second view (one demo view → other sides)
  scale_augment: 0.0        # > 0: scale the whole scene by 1/(1+A)–(1+A) (exact for a uniform scale); 0 = off
trainer:
  accelerator: auto
  devices: 1
