// mse: forward and backward entry points.
