"""Continuum model of a FREE (see tube.py, docs/continuum.md)."""
