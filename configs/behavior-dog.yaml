# a2s-behavior on the dog motion capture (27 joints, 60 Hz resampled to 10 Hz): the last 30 % of
# each clip is held out; 0.8 s observed, 2 s predicted (the clips are short). See docs/behavior.md.
data:
  dataset: dog
  fps: 10.0
  past: 8
  future: 20
  stride: 1
  test_fraction: 0.3
model:
  use_scene: false  # motion capture has no scene
  use_observer: false  # nor an observer
