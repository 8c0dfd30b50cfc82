# SAC (torchrl's SACLoss, replay buffer, SoftUpdate) on DexGraspEnv: the first stock TorchRL algorithm
# on our env, evaluated by the same evaluation stage. Settings: SACRecipeConfig in
# torchrl_dexgrasp/stages/configs.py (env, collector, sac, model, logger, checkpoint, eval).
defaults:
  - sac_schema
  - _self_

env:
  num_envs: 64
  scene:
    root_force: 277.8  # the PPO CPU preset's root
hydra:
  run:
    dir: outputs/sac/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
