"""Demonstrations: keyframe discovery, the zarr episode store, collection, the training dataset."""
