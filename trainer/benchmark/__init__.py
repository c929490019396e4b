"""The NBV benchmark: a fixed split of the catalogue by family, k-fold training over the
development families, single-step scores with bootstrap intervals and multi-view
episodes against the ground truth, on the families held out for testing."""
