"""Studies built on the simulator: the paper reproduction, its sensitivity and its figures."""
