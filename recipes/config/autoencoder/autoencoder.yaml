# Geometry autoencoder (UniDexGrasp++ supplementary B.2): PointNet (1024, 512, 64) + decoder,
# Chamfer loss, trained on P_0 clouds of sampled train tasks. `preset=paper` for the paper's sizes.
defaults:
  - preset: cpu
  - _self_

seed: 0
benchmark:
  preset: small          # procedural benchmark preset (default: 3200 train tasks)
  seed: 0
data:
  num_samples: 20000     # distinct (task, resting pose, yaw) samples (paper: 270,000)
  points: 512            # points of each training cloud (random subset of the 1024 of P_0)
  jitter: 0.01           # Gaussian jitter, as a fraction of each cloud's radius
  rotation: yaw          # random rotation augmentation: yaw (about z, like initial poses), so3, none
model:
  latent_dim: 64
  point_widths: [64, 128, 1024]
  head_widths: [512]
  decoder_widths: [256, 256]
  normalize: unit_sphere # unit_sphere (reference: shape + pose, no size) | fixed (divide by 0.15 m: size kept)
optim:
  steps: 600
  batch_size: 32
  lr: 5.0e-4             # reference: Adam 5e-4, weight decay 1e-5, cosine to 1e-7
  weight_decay: 1.0e-5
  lr_min: 1.0e-7
eval:
  every: 200
logger:
  backend: wandb         # wandb (offline: no network, no login) | csv | none
  project: torchrl-dexgrasp
  exp_name: autoencoder
checkpoint:
  every: 200
  resume: false
threads: 2

hydra:
  run:
    dir: outputs/autoencoder/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
