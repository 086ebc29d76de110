"""The axis: friction laws (friction), the sub-stepped plant (axis), the rig model and its effect vocabulary (effects), the rig simulation of a record (rigsim) and the paper-like rig (rig)."""
