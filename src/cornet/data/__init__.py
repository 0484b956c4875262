"""Datasets: the BOP format on disk, and torch datasets for training."""
