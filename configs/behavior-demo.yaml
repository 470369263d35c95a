# `make demo`'s behaviour stage: a small model trained on the demo world's ground-truth motion (its
# last video held out), minutes on 2 cores. Keys not listed keep configs/behavior.yaml's defaults.
data:
  dataset: synthetic
  test_videos: 1
train:
  steps: 400
diffusion:
  sampler: ddim
