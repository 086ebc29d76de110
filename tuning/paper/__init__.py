"""Reproduction of the paper's figures: open loop (open_loop) and closed loop (closed_loop)."""
