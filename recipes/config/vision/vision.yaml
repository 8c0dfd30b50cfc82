# State teachers -> vision student (DAgger + value). Every setting is a field of VisionRecipeConfig
# (torchrl_dexgrasp/stages/configs.py).
#   python recipes/vision.py teachers=outputs/igsl model.backbone=transpn cloud.num_points=512
defaults:
  - vision_schema
  - preset: cpu
  - _self_

hydra:
  run:
    dir: outputs/vision/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
