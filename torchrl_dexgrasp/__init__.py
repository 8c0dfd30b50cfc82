"""torchrl-dexgrasp: UniDexGrasp++ as TorchRL components, for a floating Shadow Hand on MuJoCo."""

__version__ = "0.1.0"
