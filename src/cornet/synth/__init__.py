"""Synthetic scenes: random training images with corner labels, and test datasets, in BOP format."""
