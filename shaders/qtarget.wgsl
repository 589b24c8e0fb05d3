// qtarget: forward and backward entry points.
