"""Four-FREE module commander: the motions of thesis Sec. 4.8 (``motions``) and the node."""
