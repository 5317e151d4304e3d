"""The simulator: for now the renderer of facade sequences with ground truth
(:mod:`.sequence`)."""
