"""Data: reading nuScenes-format datasets, ground truth, synthetic data, training datasets."""
