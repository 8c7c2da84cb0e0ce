"""Errors a user can fix in `depth`: bad weight files, bad checkpoints. Both are ValueErrors, so the
CLI turns them into one line ``scvo: error: ...`` and exit code 2."""


class CheckpointError(ValueError):
    """A checkpoint cannot be read or does not fit the networks; the message names the file."""


class WeightsError(ValueError):
    """A pretrained (torchvision-format) state dict is missing or does not fit the encoder."""
