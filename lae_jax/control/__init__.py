"""The closed loop: the velocity loop kernel with acceleration feedback (loop) and its linearised stability margins (linear)."""
