# Ablation overlay (docs/gmm.md, "More toy training data"): 8 more synthetic training sequences on top of
# catalogs/davis.yaml. Use after it: ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/more_toy.yaml run --stage gmm_train
extend: true
sequences:
  toy_train_9:  {source: toy, seed: 31, frames: 120, size: [240, 320], movers: 2, speed: 1.2}
  toy_train_10: {source: toy, seed: 32, frames: 120, size: [240, 320], movers: 3}
  toy_train_11: {source: toy, seed: 33, frames: 120, size: [240, 320], movers: 4, mover_speed: 0.8}
  toy_train_12: {source: toy, seed: 34, frames: 120, size: [240, 320], movers: 1}
  toy_train_13: {source: toy, seed: 35, frames: 120, size: [240, 320], movers: 5, speed: 0.8}
  toy_train_14: {source: toy, seed: 36, frames: 120, size: [240, 320], movers: 2, pause: [0.2, 0.7]}
  toy_train_15: {source: toy, seed: 37, frames: 120, size: [240, 320], movers: 3, shake: 1.5}
  toy_train_16: {source: toy, seed: 38, frames: 120, size: [240, 320], movers: 7}
params:
  gmm:
    train_sequences: [davis_bmx-trees, davis_breakdance, davis_camel, davis_car-shadow, davis_cows,
                      davis_drift-straight, davis_horsejump-high, davis_motocross-jump,
                      davis_paragliding-launch, davis_scooter-black,
                      toy_train_1, toy_train_2, toy_train_3, toy_train_4,
                      toy_train_5, toy_train_6, toy_train_7, toy_train_8,
                      toy_train_9, toy_train_10, toy_train_11, toy_train_12,
                      toy_train_13, toy_train_14, toy_train_15, toy_train_16]
