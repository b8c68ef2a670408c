"""Exact polynomials (polynomial.py, python-flint) and rigorous Taylor models (taylor.py)."""
