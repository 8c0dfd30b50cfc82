# iGSL (state): specialists per GeoCluster and DAgger + value distillation, from start=<SG_1>. Every
# setting is a field of IGSLRecipeConfig (torchrl_dexgrasp/stages/configs.py).
#   python recipes/igsl.py start=outputs/curr_geo4 igsl.clusters=4 igsl.mode=stacked env.num_envs=1024
defaults:
  - igsl_schema
  - preset: cpu
  - _self_

hydra:
  run:
    dir: outputs/igsl/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
