"""Files: atomic writes (atomic), measured logs (logs) and rig model files (model_file)."""
