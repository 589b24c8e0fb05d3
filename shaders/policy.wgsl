// policy: forward and backward entry points.
