# Wider synthetic training data (docs/gmm.md, "Wider toy training data"): 16 toy sequences that spread what the
# generator draws over the failure modes the protocol found (slow movers, long standstills, movers that fill much
# of the frame or are small, faster and slower motion per frame, faster and shakier cameras). Only existing
# generator options are used: hfov_deg sets the movers' size in the image, fps the motion per frame.
# Seeds 41-56 are used nowhere else. Use after catalogs/davis.yaml:
#   ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/toy_wide.yaml run --stage gmm_train
extend: true
sequences:
  toy_wide_1:  {source: toy, seed: 41, frames: 120, size: [240, 320], movers: 1, mover_speed: 0.4}
  toy_wide_2:  {source: toy, seed: 42, frames: 120, size: [240, 320], movers: 2, mover_speed: 0.3, pause: [0.2, 0.8]}
  toy_wide_3:  {source: toy, seed: 43, frames: 120, size: [240, 320], movers: 3, hfov_deg: 40.0}
  toy_wide_4:  {source: toy, seed: 44, frames: 120, size: [240, 320], movers: 1, hfov_deg: 35.0, mover_speed: 0.5}
  toy_wide_5:  {source: toy, seed: 45, frames: 120, size: [240, 320], movers: 4, hfov_deg: 80.0}
  toy_wide_6:  {source: toy, seed: 46, frames: 120, size: [240, 320], movers: 2, fps: 15.0}
  toy_wide_7:  {source: toy, seed: 47, frames: 120, size: [240, 320], movers: 3, fps: 60.0}
  toy_wide_8:  {source: toy, seed: 48, frames: 120, size: [240, 320], movers: 2, speed: 2.0}
  toy_wide_9:  {source: toy, seed: 49, frames: 120, size: [240, 320], movers: 5, speed: 0.3, mover_speed: 0.5}
  toy_wide_10: {source: toy, seed: 50, frames: 120, size: [240, 320], movers: 1, pause: [0.0, 0.5]}
  toy_wide_11: {source: toy, seed: 51, frames: 120, size: [240, 320], movers: 6, mover_speed: 2.0}
  toy_wide_12: {source: toy, seed: 52, frames: 120, size: [240, 320], movers: 2, speed: 1.5, shake: 3.0}
  toy_wide_13: {source: toy, seed: 53, frames: 120, size: [240, 320], movers: 7, hfov_deg: 50.0}
  toy_wide_14: {source: toy, seed: 54, frames: 120, size: [240, 320], movers: 1, hfov_deg: 45.0, mover_speed: 0.7, pause: [0.4, 0.9]}
  toy_wide_15: {source: toy, seed: 55, frames: 120, size: [240, 320], movers: 3, fps: 20.0, speed: 0.5}
  toy_wide_16: {source: toy, seed: 56, frames: 120, size: [240, 320], movers: 4, mover_speed: 0.6, hfov_deg: 55.0, shake: 2.0}
params:
  gmm:
    train_sequences: [davis_bmx-trees, davis_breakdance, davis_camel, davis_car-shadow, davis_cows,
                      davis_drift-straight, davis_horsejump-high, davis_motocross-jump,
                      davis_paragliding-launch, davis_scooter-black,
                      toy_train_1, toy_train_2, toy_train_3, toy_train_4,
                      toy_train_5, toy_train_6, toy_train_7, toy_train_8,
                      toy_wide_1, toy_wide_2, toy_wide_3, toy_wide_4, toy_wide_5, toy_wide_6, toy_wide_7, toy_wide_8,
                      toy_wide_9, toy_wide_10, toy_wide_11, toy_wide_12, toy_wide_13, toy_wide_14, toy_wide_15, toy_wide_16]
