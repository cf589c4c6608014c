"""Lumped dynamic model of a FREE (thesis ch. 2-3) and the simulator node (drop-in for the rig)."""
