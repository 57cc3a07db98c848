# Motion-mask protocol (docs/gmm.md, "Protocol"): static scenes and sequences with movers, split into
# validation (every masks decision was made on these) and test (reported only, never looked at while deciding).
# Use after catalogs/davis.yaml:
#   ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/masks_protocol.yaml --data-dir DATA run --to flow
#   ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/masks_protocol.yaml --data-dir DATA run --to features
#   .venv/bin/python benchmarks/masks_start.py --data-dir DATA --split validation
# Toy seeds 401-402 and 501-503 are used nowhere else (no training, no tracking or mapping setting).
extend: true
sequences:
  # validation, static: the real TUM fr2/desk excerpt (the only real static scene here) and two toy scenes without movers
  tum_desk:
    source: tum
    path: ../../shared/data/tum/fr2_desk_20
    camera: ../../shared/data/tum/fr2_desk_20/camera.yaml
  toy_static_val_1:  {source: toy, seed: 401, frames: 120, size: [240, 320], movers: 0}
  toy_static_val_2:  {source: toy, seed: 402, frames: 120, size: [240, 320], movers: 0, speed: 1.5}
  # test, static: toy scenes without movers, other seeds and camera speeds
  toy_static_test_1: {source: toy, seed: 501, frames: 120, size: [240, 320], movers: 0}
  toy_static_test_2: {source: toy, seed: 502, frames: 120, size: [240, 320], movers: 0, speed: 0.5}
  toy_static_test_3: {source: toy, seed: 503, frames: 120, size: [240, 320], movers: 0, speed: 1.5, shake: 2.0}
  # test, movers: the tracking benchmark's toy test seeds (no masks decision and no training used them)
  toy_test_101:      {source: toy, seed: 101, frames: 120, size: [240, 320], movers: 1}
  toy_test_102:      {source: toy, seed: 102, frames: 120, size: [240, 320], movers: 3}
  toy_test_103:      {source: toy, seed: 103, frames: 120, size: [240, 320], movers: 5, speed: 1.5}
