"""Tools, not part of the generator (which never imports them): simulation and attacks
(simulate.py, testing only), LaTeX (latex.py) and plots (plot.py), the benchmarks (bench.py)."""
