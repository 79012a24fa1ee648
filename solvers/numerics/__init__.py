"""Numerical machinery the backends share over the one model: compiled and traced residuals,
least squares, marginals."""
