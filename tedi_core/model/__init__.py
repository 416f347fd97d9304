"""The model: the 1D U-Net, the noise schedule, the losses, training and self-describing
checkpoints (with the sampling advice they carry)."""
