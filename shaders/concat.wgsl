// concat: forward and backward entry points.
