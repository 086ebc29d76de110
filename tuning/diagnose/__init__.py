"""The diagnose and diagnose-bench commands: orchestration (run), figures (plots), the hidden-effect rigs (hidden) and the bench (bench)."""
