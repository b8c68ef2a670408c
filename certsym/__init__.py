"""certsym: exactly re-checkable safety certificates for BNN-controlled systems.

Pipeline, one module per concept:
system -> controller -> approximation -> taylor -> barrier -> exact -> weights ->
certificate -> checker (independent, trusted) -> export.
"""

__version__ = "0.1.0"
