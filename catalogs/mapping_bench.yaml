# Mapping speed (benchmarks/mapping.py): 240x320 toy sequences of 120 and 900 frames. Tracking and mapping use
# the ground-truth masks, so flow and masks need not run for 900 frames (the map stage's work is the same).
sequences:
  toy_bench_120: {source: toy, seed: 11, frames: 120, size: [240, 320], movers: 2}
  toy_bench_900: {source: toy, seed: 11, frames: 900, size: [240, 320], movers: 2}
params:
  tracking:
    masks: gt
