"""solvers/fixed_lag"""
