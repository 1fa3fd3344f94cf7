"""Models: feature models and matching, point-pair-feature detection, shape descriptors and classifiers."""
