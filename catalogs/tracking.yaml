# Tracking quality: validation sequences (every tracking setting was chosen on them) and test sequences
# (reported only; no decision looked at them). `benchmarks/tracking_quality.py` runs it; see docs/tracking.md.
# The composites must be written first (catalogs/composites.yaml says how; the benchmark writes missing ones).
sequences:
  # validation: the default catalog's toy scenes
  toy_walker:      {source: toy, seed: 1, frames: 120, size: [240, 320], movers: 1}
  toy_crowd:       {source: toy, seed: 2, frames: 120, size: [240, 320], movers: 5, speed: 1.5}
  # validation: DAVIS-on-TUM crowds (40 % of each frame, from the start) with objects from the motion
  # model's DAVIS validation sequences, none of them the test composites' (chose the masks' start settings)
  crowd_val_1:
    source: tum
    path: ../data/01_raw/composites/crowd_val_1
    camera: ../data/01_raw/composites/crowd_val_1/camera.yaml
  crowd_val_2:
    source: tum
    path: ../data/01_raw/composites/crowd_val_2
    camera: ../data/01_raw/composites/crowd_val_2/camera.yaml
  crowd_val_3:
    source: tum
    path: ../data/01_raw/composites/crowd_val_3
    camera: ../data/01_raw/composites/crowd_val_3/camera.yaml
  # test: toy seeds no setting was chosen on (nor the motion model trained or validated on)
  toy_test_101:    {source: toy, seed: 101, frames: 120, size: [240, 320], movers: 1}
  toy_test_102:    {source: toy, seed: 102, frames: 120, size: [240, 320], movers: 3}
  toy_test_103:    {source: toy, seed: 103, frames: 120, size: [240, 320], movers: 5, speed: 1.5}
  # real: the TUM fr2/desk excerpt alone and with DAVIS objects pasted in
  tum_desk:
    source: tum
    path: ../../shared/data/tum/fr2_desk_20
    camera: ../../shared/data/tum/fr2_desk_20/camera.yaml
  composite_one:
    source: tum
    path: ../data/01_raw/composites/composite_one
    camera: ../data/01_raw/composites/composite_one/camera.yaml
  composite_crowd:
    source: tum
    path: ../data/01_raw/composites/composite_crowd
    camera: ../data/01_raw/composites/composite_crowd/camera.yaml
