"""The simulated world: for now the camera renderer that makes facade sequences with ground truth."""
