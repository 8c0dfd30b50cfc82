# @package _global_
# The paper's sizes: 270,000 sampled tasks, 1024-point clouds, the default benchmark.
preset_name: paper
benchmark:
  preset: default
data:
  num_samples: 270000
  points: 1024
optim:
  steps: 100000
eval:
  every: 5000
checkpoint:
  every: 5000
