// cosine: forward and backward entry points.
