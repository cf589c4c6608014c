"""Launcher, launch files, YAML configs, recorder and bag tools for the FREE bench."""
