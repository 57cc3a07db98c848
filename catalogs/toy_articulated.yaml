# Articulated people in the toy training data (docs/gmm.md, "Articulated people in the toy training data"): the 8
# toy training sequences of catalogs/davis.yaml (same seeds, rooms, cameras, mover paths and speeds) with every
# person drawn as head, torso and swinging legs and arms (`articulated: true`, docs/toy.md) instead of one rigid
# box, so the toy movers are non-rigid like DAVIS's people and animals. Carts and robots stay rigid. Use after
# catalogs/davis.yaml; the training list swaps toy_train_N for toy_art_N:
#   ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/toy_articulated.yaml run --stage gmm_train
extend: true
sequences:
  toy_art_1: {source: toy, seed: 11, frames: 120, size: [240, 320], movers: 2, articulated: true}
  toy_art_2: {source: toy, seed: 12, frames: 120, size: [240, 320], movers: 3, speed: 1.5, articulated: true}
  toy_art_3: {source: toy, seed: 13, frames: 120, size: [240, 320], movers: 1, mover_speed: 0.6, articulated: true}
  toy_art_4: {source: toy, seed: 14, frames: 120, size: [240, 320], movers: 5, articulated: true}
  toy_art_5: {source: toy, seed: 15, frames: 120, size: [240, 320], movers: 1, pause: [0.1, 0.5], articulated: true}
  toy_art_6: {source: toy, seed: 16, frames: 120, size: [240, 320], movers: 4, speed: 0.5, articulated: true}
  toy_art_7: {source: toy, seed: 17, frames: 120, size: [240, 320], movers: 2, mover_speed: 1.5, shake: 2.0, articulated: true}
  toy_art_8: {source: toy, seed: 18, frames: 120, size: [240, 320], movers: 6, pause: [0.5, 0.9], articulated: true}
params:
  gmm:
    train_sequences: [davis_bmx-trees, davis_breakdance, davis_camel, davis_car-shadow, davis_cows,
                      davis_drift-straight, davis_horsejump-high, davis_motocross-jump,
                      davis_paragliding-launch, davis_scooter-black,
                      toy_art_1, toy_art_2, toy_art_3, toy_art_4, toy_art_5, toy_art_6, toy_art_7, toy_art_8]
