"""Aggregation of results and the paper's figures."""
