"""Closed-loop simulation: the vectorised offline loops and the simulator node's vehicle."""
