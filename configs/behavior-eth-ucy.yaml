# a2s-behavior on ETH/UCY (standard protocol: 8 observed and 12 predicted steps at 2.5 Hz, leave one
# scene out, best of 20); see docs/behavior.md. Keys not listed keep configs/behavior.yaml's defaults.
data:
  dataset: eth-ucy
  fps: 2.5
  past: 8
  future: 12
  stride: 1
  max_observers: 8
  scene: eth
  # ω_h: where the file's pedestrians have been seen so far (chosen on the training files, BENCHMARKS.md:
  # with train.clutter 0.5, four held-out scenes 0.162 / 0.274 against 0.170 / 0.295 without it)
  history: true
model:
  use_scene: false  # ETH/UCY has no scene grid
  # chosen on the training files (bench_behavior.py eth-ucy-val, BENCHMARKS.md): 20 goal hypotheses trained
  # best-of-K (FDE 0.366 against the denoiser's 0.405), without the other pedestrians (with them the head
  # overfits: 0.378), trained longer (6000 steps of 256: 0.236 / 0.360 against 0.254 / 0.366)
  goal_stage: hypotheses
  goal_hypotheses: 20
  # the head predicts each hypothesis's whole path, not only its goal (no path denoiser): validation
  # 0.205 / 0.354 against 0.236 / 0.360 with the path denoiser after the goal head
  path_stage: hypotheses
  goal_hidden: 256
  use_observer: false
train:
  steps: 6000
  batch: 256
  clutter: 0.5  # half the training maps overlaid with another window's: without it univ's crowd fails (0.582 FDE); 0.25 and 0.75 in BENCHMARKS.md
eval:
  sampler: ddim
  k: 20
  trials: 3
  max_windows: 100000  # every standard test window
diffusion:
  sampler: ddim  # 10 deterministic steps: the 24k univ windows × 20 samples stay minutes, not hours
  ddim_steps: 10
  goal_sampler: ddpm  # chosen on the training files (bench_behavior.py eth-ucy-val): FDE 0.453 against DDIM's 0.472
  goal_pool: 100  # (a goal denoiser only: model.goal_stage=diffusion) 20 goals = k-means centres of 100 samples; chosen on the training files (FDE 0.384 against 0.464)
