"""solvers/factor_graph"""
