# @package _global_
# The vision student on a laptop CPU: the compare benchmark (the teachers' tasks), 64 envs, a
# 512-point cloud (docs/pointcloud.md: what the cameras see), a narrower PointNet, 2M frames.
preset_name: cpu
env:
  objects: procedural
  benchmark_preset: compare
  num_tasks: 64
  num_envs: 64
  scene:
    root_force: 277.8  # as the teachers' training (the cpu presets)
cloud:
  num_points: 512
model:
  backbone: pn
  # narrower than the paper's (docs/vision.md, "Cost"); model.backbone=transpn gets its own
  pn: {point_widths: [64, 128], head_widths: [128], out_dim: 64}
  transpn: {embed: 64, point_widths: [64, 64], out_dim: 64}
  hidden: [256, 256, 128]
distill:
  buffer_steps: 200  # 200 steps x 64 envs of clouds: about 140 MB
  replay_ratio: 1  # 2 epochs over as many buffered samples as frames collected: the pn student's
  epochs: 2        # training step costs about 1.6 ms per sample here (docs/vision.md)
collector:
  total_frames: 2000000
  rollout_steps: 1
igsl:
  # the vision specialists' PPO batch: 64 envs x 32 steps = 2048 frames per update, as the state
  # specialists' 256 x 8; at 64 x 8 they got worse on their own clusters (docs/vision.md, "PPO's batch")
  rollout_steps: 32
eval:
  episodes_per_task: 4
  max_tasks: 16
checkpoint:
  min_seconds: 120  # the distiller's checkpoint holds its 140 MB buffer: every 2 min, not every 50 updates (~13 s)
