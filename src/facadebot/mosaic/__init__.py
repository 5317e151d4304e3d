"""Mosaicing and occlusion removal (paper, section III). A pure library: arrays in, arrays out."""
