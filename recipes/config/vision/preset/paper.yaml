# @package _global_
# The paper's vision student, for a GPU learner (device=cuda): the default benchmark (the teachers' must be
# the paper presets' too), the reference's 20 envs, a 1024-point cloud (48 x 48 rays per camera: >= 1024
# hits in 95 % of envs, docs/pointcloud.md; the rest padded with zero masks), the paper's backbone widths
# (model.pn / model.transpn defaults), Table B's MLP, and the reference's DAgger + value (5 epochs over the
# whole 2000-step buffer at every env step: distill.* defaults). collector.total_frames: the schema's.
preset_name: paper
env:
  objects: procedural
  benchmark_preset: default
  num_tasks: null
  num_envs: 20
cloud:
  num_points: 1024
  resolution: 48
model:
  hidden: [1024, 1024, 512, 512]
  critic_hidden: [1024, 1024, 512, 512]
