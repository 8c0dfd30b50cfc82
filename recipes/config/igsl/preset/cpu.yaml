# @package _global_
# iGSL on a laptop CPU: the compare benchmark and its committed encoder (as the curriculum's cpu preset),
# 4 clusters, 2M frames per specialist and 2M of distillation per iteration.
preset_name: cpu
env:
  objects: procedural
  benchmark_preset: compare
  num_tasks: 64
  latent: benchmarks/results/ae_compare_encoder.pt
  num_envs: 256
  scene:
    root_force: 277.8  # as the start policy's training (the cpu presets)
igsl:
  clusters: 4
  specialist_frames: 2000000
  distill_frames: 2000000
distill:
  # the reference trains 5 epochs over its whole 2000-step buffer at every env step (10,000 gradient
  # samples per frame): weeks on 2 cores. Here 5 epochs over 8 x the batch (40 per frame), from the
  # last 500 steps of every env (128k labels, about 150 MB); docs/distillation.md
  replay_ratio: 8
  buffer_steps: 500
checkpoint:
  min_seconds: 120  # the distiller's checkpoint holds its 150 MB buffer: every 2 min, not every 50 updates (~8 s)
