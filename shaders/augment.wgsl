// augment: forward and backward entry points.
