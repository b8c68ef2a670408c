"""certsym.checker: the independent, trusted checker (docs/CERTIFICATE.md), the whole trusted
base. It imports nothing else from certsym (only the standard library, sympy, mpmath,
python-flint, numpy); one module per claim kind, on values.py (readers) and arithmetic.py;
refutation files (checked counterexamples) in refutation.py and enclosure.py."""

from .arithmetic import is_psd  # noqa: F401
from .refutation import check_refutation  # noqa: F401
from .values import Malformed  # noqa: F401
from .verdict import check_certificate, main  # noqa: F401  (the public names)
