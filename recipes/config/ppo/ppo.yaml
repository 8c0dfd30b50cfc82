# PPO on DexGraspEnv. Every setting is a field of the dataclasses in torchrl_dexgrasp/stages/configs.py
# (PPORecipeConfig: env, collector, loss, optim, model, logger, checkpoint, eval); a preset sets sizes.
#   python recipes/ppo.py preset=paper loss.epochs=3 optim.kl=approx env.scene.root_force=833.3
defaults:
  - ppo_schema
  - preset: cpu
  - optim: default  # optim=fast: the fastest update of the same schedule (docs/ppo.md)
  - _self_

hydra:
  run:
    dir: outputs/ppo/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
