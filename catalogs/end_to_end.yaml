# The whole method end to end on a dask cluster (benchmarks/end_to_end.py, case "dask"): the default catalog's
# two toy sequences (kept: `extend: true`) and two more toy seeds, on a local cluster of 2 workers.
extend: true
sequences:
  toy_extra1: {source: toy, seed: 22, frames: 120, size: [240, 320], movers: 2}
  toy_extra2: {source: toy, seed: 23, frames: 120, size: [240, 320], movers: 3}
