# PPO on DexGraspEnv (UniDexGrasp++ Table B defaults). `preset=paper` for the paper's sizes.
defaults:
  - ppo_preset: cpu
  - _self_

seed: 0
env:
  objects: builtin       # builtin | procedural
  category: box          # built-in object (objects=builtin)
  scale: 0.10
  benchmark_preset: small  # objects=procedural
  split: train
  num_tasks: 30          # first tasks of the split (objects=procedural)
  num_categories: null   # or: num_tasks // num_categories tasks of each of the split's first categories
  reward: paper          # paper | reference
  scene: {}              # SceneConfig overrides (the CPU preset sets root_force), e.g. ++env.scene.root_torque=1.0 (docs/env.md)
loss:
  gamma: 0.96
  gae_lambda: 0.95
  clip_epsilon: 0.2
  entropy_coeff: 0.0
  value_coeff: 1.0
optim:
  lr: 3.0e-4
  desired_kl: 0.016
  max_grad_norm: 1.0
collector:
  rollout_steps: 8
  epochs: 5
  minibatches: 4
logger:
  backend: wandb         # wandb (offline) | csv | none
  project: torchrl-dexgrasp
  exp_name: ppo
model:
  obs_norm: true         # running observation normalisation (the reference has none)
eval:                    # after training: deterministic episodes on the training tasks (+ unseen splits)
  episodes_per_task: 10  # 0: no evaluation
  max_tasks: 30          # first tasks of each unseen split (objects=procedural)
  video: false           # rollout.gif (needs an offscreen GL context)
checkpoint:
  every: 50              # updates
threads: 0              # torch threads (0: all CPUs); MuJoCo uses all CPUs either way
precision: fp32        # fp32 | bf16 (autocast the update; see benchmarks/train_throughput.py)
device: cpu            # the learner's (networks, rollout, update): cpu | cuda | cuda:N; physics stays on CPU
resume: false          # continue the run in hydra.run.dir from its checkpoint.pt

hydra:
  run:
    dir: outputs/ppo/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
