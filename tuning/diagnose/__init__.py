"""The diagnose and diagnose-bench commands: orchestration (run), figures (plots) and the bench on the synthetic rigs of :mod:`lae_jax.diagnosis.synthetic` (bench)."""
