"""The segmentation network and its training: Fast-SCNN, inference (segmenter), supervised and
continual training with replay, augmentations, checkpoints."""
