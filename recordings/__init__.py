"""The recording format: the contract between the capture daemon and the trainer."""
