# Geometry autoencoder (UniDexGrasp++ supplementary B.2): PointNet (1024, 512, 64) + decoder, Chamfer
# loss, trained on P_0 clouds of sampled train tasks. Settings: AutoencoderRecipeConfig in
# torchrl_dexgrasp/stages/configs.py (benchmark, data, model, optim, eval, logger, checkpoint);
# `preset=paper` for the paper's sizes.
defaults:
  - autoencoder_schema
  - preset: cpu
  - _self_

hydra:
  run:
    dir: outputs/autoencoder/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
