"""solvers/pf"""
