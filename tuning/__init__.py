"""The lae_jax application layer: paper reproduction, benchmarks and the ``lae-tune`` CLI."""
