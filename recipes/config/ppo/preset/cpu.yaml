# @package _global_
# A laptop-CPU preset: fewer envs, smaller networks, a lower initial std and a slower root.
preset_name: cpu
env:
  num_envs: 256
  scene:
    root_force: 277.8  # a root 3x slower per unit action than the reference (833.3 N); docs/results.md
collector:
  total_frames: 2000000
model:
  hidden: [256, 256, 128]
  init_std: 0.5        # Table B: 0.8; 0.5 learns faster on the box (docs/results.md, init-std screen)
