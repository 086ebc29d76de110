"""Diagnosis from measured data: the force residual of a rig model and the fit of every effect (identify)."""
