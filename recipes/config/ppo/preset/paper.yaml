# @package _global_
# Table B of the supplementary: 1024 envs, (1024, 1024, 512, 512) ELU networks, the reference root.
preset_name: paper
env:
  num_envs: 1024
collector:
  total_frames: 10000000
model:
  hidden: [1024, 1024, 512, 512]
  init_std: 0.8
