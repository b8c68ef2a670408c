"""Input and output: system files (system.py), the Bayesian network (controller.py), certificate
files (certificate.py)."""
