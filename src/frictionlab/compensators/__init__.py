"""Compensator kinds: the interface every observer and controller implements, and their registry."""
