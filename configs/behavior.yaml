# a2s-behavior (a2s_behavior.config.BehaviorConfig): every key with its default; see docs/behavior.md
data:
  dataset: synthetic
  fps: 10.0
  past: 8
  future: 56
  stride: 2
  max_observers: 1
  crop_cells:
  - 32
  - 32
  - 8
  crop_voxel: 0.2
  root: null
  scene: eth
  history: false  # ω_h (eth-ucy): where the file's pedestrians have been seen so far (docs/behavior.md)
  heading_steps: 1
  videos: 200
  frames: 600
  days: 50
  world_seed: 1
  test_videos: 8
  test_fraction: 0.25
  train_files: []
  test_files: []
model:
  method: hierarchical
  use_observer: true
  use_scene: true
  use_past: true
  use_place: false  # ω_w, the world pose (x, y, heading), for data without a scene map (docs/behavior.md)
  frame: ego
  code_dim: 64
  shared_codes: true
  goal_hidden: 128
  goal_stage: diffusion  # or hypotheses: goal_hypotheses goals at once, best-of-K trained (docs/behavior.md)
  goal_hypotheses: 20
  path_stage: diffusion  # or hypotheses (with goal_stage hypotheses): the head predicts each hypothesis's whole path
  path_final_weight: 1.0  # path_stage hypotheses: a hypothesis's cost is its ADE + this × its FDE
  path_best_of: joint  # path_stage hypotheses: one winner by that cost, or separate: min ADE + w min FDE
  unet_base: 32
  unet_levels: 2
diffusion:
  steps: 50
  schedule: cosine
  cond_drop: 0.1
  guidance: 1.0
  sampler: ddpm
  goal_sampler: ddpm
  ddim_steps: 10
  clip_x0: 5.0
  goal_pool: 0  # >K: K goals = k-means centres of this many samples (best-of-K evaluation; Y-Net's trick)
train:
  steps: 4000
  batch: 64
  lr: 0.001
  weight_decay: 0.0001
  seed: 0
  checkpoint_every: 500
  mirror: false  # flip windows left-right at random (data without a scene or a body only)
  speed_scale: 1.0  # scale windows' positions by a log-uniform factor in [1/s, s] (1: off)
  clutter: 0.0  # data.history: overlay a window's map with another's, with this probability (0: off)
eval:
  k: 16
  trials: 12
  max_windows: 200
  sampler: ddim
  test_windows: every  # eth-ucy: every 8 + 12 window (Trajectron++, MID), or social-gan (its loader's subset)
