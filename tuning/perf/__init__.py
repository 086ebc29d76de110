"""Performance studies: the throughput bench (bench) and gradients over long horizons (gradients)."""
