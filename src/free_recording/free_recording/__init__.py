"""The bench's recorder and player nodes: every run to a bag (MCAP), a bag back into a graph."""
