# Evaluate a policy: deterministic actions, a fixed number of episodes per task, both success
# definitions per split, category and scale (stages/evaluate.py). Settings: EvaluateRecipeConfig
# in torchrl_dexgrasp/stages/configs.py; scene.<field>=... overrides the policy's trained scene.
defaults:
  - evaluate_schema
  - _self_

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
