"""Summarisers of stored sweeps, one module per kind (see ``..summarise.SUMMARIES``)."""
