"""The one error type of the generator side: its message is a complete one-line explanation."""


class CertsymError(Exception):
    """Bad input or an impossible request; the CLI prints the message and exits non-zero."""


class NotCertified(CertsymError):
    """The input is fine but no certificate was found (infeasible at this degree, ...)."""
