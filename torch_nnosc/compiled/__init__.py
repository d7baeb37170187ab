"""Running a controller's pure step function eagerly or compiled ahead of time (torch.export + AOTInductor)."""
