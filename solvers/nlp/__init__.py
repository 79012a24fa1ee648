"""solvers/nlp"""
