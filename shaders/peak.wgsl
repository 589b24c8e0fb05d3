// peak: forward and backward entry points.
