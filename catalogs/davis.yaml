# DAVIS 2016 (../shared/data/davis2016) + synthetic toy sequences for training the motion model.
#   ggd-flow --catalog catalogs/davis.yaml run --stage gmm_train     # trains data/models/gmm/alike-n.pt
# Split by sequence (docs/gmm.md): 10 DAVIS + 8 toy sequences train; 4 DAVIS + 1 toy validate
# (early stopping). The default catalog's toy_walker / toy_crowd are never trained on. The protocol
# (validation / test, DAVIS cross-validation) is docs/gmm.md, "Protocol".
#
# Your own DAVIS: the dataset root is set once, on the `&davis_root` line of the first entry below
# (every other entry refers to it with `*davis_root`); an absolute path, or relative to this file's folder.
# It is the folder holding JPEGImages/480p/<sequence>/ and Annotations/480p/<sequence>/, from
#   DAVIS 2016: https://davischallenge.org/davis2016/code.html ("DAVIS-data.zip", 480p), or
#   DAVIS 2017: https://davischallenge.org/davis2017/code.html ("TrainVal", 480p; it holds these 14
#               sequences too, with per-object palette masks, read as one moving foreground).
# Copy this file to change the root without touching the repository; gmm_train says what to get when it is missing.
extend: true

sequences:
  davis_bmx-trees:          {source: davis, path: &davis_root ../../shared/data/davis2016, sequence: bmx-trees}
  davis_breakdance:         {source: davis, path: *davis_root, sequence: breakdance}
  davis_camel:              {source: davis, path: *davis_root, sequence: camel}
  davis_car-shadow:         {source: davis, path: *davis_root, sequence: car-shadow}
  davis_cows:               {source: davis, path: *davis_root, sequence: cows}
  davis_drift-straight:     {source: davis, path: *davis_root, sequence: drift-straight}
  davis_horsejump-high:     {source: davis, path: *davis_root, sequence: horsejump-high}
  davis_motocross-jump:     {source: davis, path: *davis_root, sequence: motocross-jump}
  davis_paragliding-launch: {source: davis, path: *davis_root, sequence: paragliding-launch}
  davis_scooter-black:      {source: davis, path: *davis_root, sequence: scooter-black}
  davis_blackswan:          {source: davis, path: *davis_root, sequence: blackswan}
  davis_dog:                {source: davis, path: *davis_root, sequence: dog}
  davis_libby:              {source: davis, path: *davis_root, sequence: libby}
  davis_soapbox:            {source: davis, path: *davis_root, sequence: soapbox}
  toy_train_1: {source: toy, seed: 11, frames: 120, size: [240, 320], movers: 2}
  toy_train_2: {source: toy, seed: 12, frames: 120, size: [240, 320], movers: 3, speed: 1.5}
  toy_train_3: {source: toy, seed: 13, frames: 120, size: [240, 320], movers: 1, mover_speed: 0.6}
  toy_train_4: {source: toy, seed: 14, frames: 120, size: [240, 320], movers: 5}
  toy_train_5: {source: toy, seed: 15, frames: 120, size: [240, 320], movers: 1, pause: [0.1, 0.5]}
  toy_train_6: {source: toy, seed: 16, frames: 120, size: [240, 320], movers: 4, speed: 0.5}
  toy_train_7: {source: toy, seed: 17, frames: 120, size: [240, 320], movers: 2, mover_speed: 1.5, shake: 2.0}
  toy_train_8: {source: toy, seed: 18, frames: 120, size: [240, 320], movers: 6, pause: [0.5, 0.9]}
  toy_val_1:   {source: toy, seed: 21, frames: 120, size: [240, 320], movers: 3}

params:
  gmm:
    train_sequences: [davis_bmx-trees, davis_breakdance, davis_camel, davis_car-shadow, davis_cows,
                      davis_drift-straight, davis_horsejump-high, davis_motocross-jump,
                      davis_paragliding-launch, davis_scooter-black,
                      toy_train_1, toy_train_2, toy_train_3, toy_train_4,
                      toy_train_5, toy_train_6, toy_train_7, toy_train_8]
    val_sequences: [davis_blackswan, davis_dog, davis_libby, davis_soapbox, toy_val_1]
