// tanh: forward and backward entry points.
