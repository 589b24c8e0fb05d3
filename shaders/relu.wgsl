// relu: forward and backward entry points.
