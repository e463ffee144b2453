"""Scoring against known truth: accuracy, the Cramér-Rao bound and the benchmark."""
