"""Every part's settings as plain dataclasses, in modules that import neither torch, torchrl, MuJoCo nor trimesh:
the recipes check a command line against them (``utils.config.check_overrides``) in under a second, before the
heavy imports. Each part re-exports its own classes (``algorithms.PPOLossConfig``, ``runners.CollectorConfig``, ...);
the recipes compose them in :mod:`torchrl_dexgrasp.stages.configs`."""
