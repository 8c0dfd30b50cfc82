# PPO through a curriculum (GeoCurriculum, the object curriculum, or none). Every setting is a field of
# CurriculumRecipeConfig (torchrl_dexgrasp/stages/configs.py): the PPO recipe's groups plus `curriculum`.
#   python recipes/curriculum.py env.objects=procedural env.benchmark_preset=compare env.num_tasks=64 \
#       env.latent=benchmarks/results/ae_compare_encoder.pt curriculum.kind=geo curriculum.levels=[1,16,64]
defaults:
  - curriculum_schema
  - preset: cpu
  - optim: default  # optim=fast: the fastest update of the same schedule (docs/ppo.md)
  - _self_

hydra:
  run:
    dir: outputs/curriculum/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
