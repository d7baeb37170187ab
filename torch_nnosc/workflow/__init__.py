"""Experiments built from a config: config files and their specs, building, checkpoints, the closed-loop
runner (warm-up passes, Table 1), the gain tuner, the identify step, TensorBoard logging and plots."""
