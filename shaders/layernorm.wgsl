// layernorm: forward and backward entry points.
