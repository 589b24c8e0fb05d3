// ema: forward and backward entry points.
