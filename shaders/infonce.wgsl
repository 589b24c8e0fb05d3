// infonce: forward and backward entry points.
