# @package _global_
# Table B sizes with the paper's curriculum levels on the default benchmark (env.latent: its encoder).
preset_name: paper
env:
  objects: procedural
  benchmark_preset: default
  num_tasks: null
  num_envs: 1024
collector:
  total_frames: 60000000
model:
  hidden: [1024, 1024, 512, 512]
  init_std: 0.8
curriculum:
  kind: geo
  levels: [1, 300, 900]  # the paper's 1 -> 300 -> 900 -> all; needs env.latent=<encoder of the default benchmark>
  stage_frames: [10000000, 10000000, 10000000]
  bank_samples: 32768  # about 10 per task of the default preset (the paper: ~270k, ~85 per task); docs/curriculum.md
