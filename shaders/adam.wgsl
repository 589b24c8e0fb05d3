// adam: forward and backward entry points.
