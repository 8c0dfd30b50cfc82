# Evaluate a policy: deterministic actions, a fixed number of episodes per task, both success
# definitions per split and category (stages/evaluate.py).
seed: 0
policy: scripted         # scripted | a PPO run directory or its checkpoint.pt
tasks:
  objects: builtin       # builtin | procedural
  category: box          # objects=builtin
  scale: 0.10
  benchmark_preset: small  # objects=procedural
  splits: [train, unseen_object, unseen_category]
  max_tasks: 30          # first tasks of each split (null: all)
  num_categories: null   # train split only: max_tasks // num_categories of each first category (as the PPO recipe's env.num_categories)
scene: null              # SceneConfig overrides, e.g. ++scene.root_force=277.8; null: the scene the policy's checkpoint was trained in
episodes_per_task: 10
num_envs: 256
video: true              # rollout.gif of the first envs (needs an offscreen GL; skipped with a warning otherwise)
video_envs: 4
threads: 0               # torch threads (0: all CPUs)

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
