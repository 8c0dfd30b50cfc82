"""Objects and tasks: meshes, scales, resting poses. Knows nothing of TorchRL or MuJoCo."""
