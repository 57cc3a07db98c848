# The whole method end to end on one long sequence (benchmarks/end_to_end.py, case "900"): 900 frames, 240x320.
sequences:
  toy_long: {source: toy, seed: 21, frames: 900, size: [240, 320], movers: 2}
