// conv2d: forward and backward entry points.
