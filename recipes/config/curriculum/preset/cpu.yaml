# @package _global_
# The curriculum recipe on a laptop CPU: the PPO cpu preset on the compare benchmark, Geo(4), 20M frames.
preset_name: cpu
env:
  objects: procedural
  benchmark_preset: compare
  num_tasks: 64
  latent: benchmarks/results/ae_compare_encoder.pt  # the committed encoder of the compare benchmark
  num_envs: 256
  scene:
    root_force: 277.8  # a root 3x slower per unit action than the reference (833.3 N); docs/results.md
collector:
  total_frames: 20000000
model:
  hidden: [256, 256, 128]
  init_std: 0.5
curriculum:
  kind: geo
  levels: [1, 16, 64]  # Geo(4): 1 -> 16 -> 64 -> all (curriculum.levels=[1,32] with two budgets: Geo(3))
  stage_frames: [2000000, 3000000, 5000000]
