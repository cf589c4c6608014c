"""Variense VMU931 (binary frames): protocol and node."""
