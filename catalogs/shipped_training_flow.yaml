# The flow the shipped motion model (ggd_flow/motion/weights/gmm_alike-n.pt) was trained on: OpenCV's DIS
# `medium` preset unchanged (refinement at half resolution, 12-px patches). The flow stage's default is finer
# (full resolution, 6-px patches); the shipped model scores higher with the finer flow at inference, and a
# model trained on the finer flow scored lower (docs/gmm.md, "Flow resolution"). Reproduce the shipped model
# in its own data folder, so the finer flow of your evaluation runs stays cached:
#   ggd-flow --catalog catalogs/davis.yaml --catalog catalogs/shipped_training_flow.yaml --data-dir data_train \
#       run --stage gmm_train
params:
  flow:
    dis_finest_scale: null
    dis_patch_size: null
    dis_patch_stride: null
