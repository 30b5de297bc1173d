"""Evaluation of a representation: test sets, the next-frame error, probes (ridge R^2, GTC, KNN-MSE)."""
