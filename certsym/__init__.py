"""certsym: exactly re-checkable safety certificates for BNN-controlled systems.

The public API (api.py) is re-exported here: load_system, generate, barrier, weights, check,
refute, write_json, write_latex, write_plot, and the result types. It is loaded on first use,
so that `import certsym.checker` (the trusted checker) needs none of the generator's libraries.
The layout is in README.md ("Module map").
"""

from certsym.lazy import lazy_module
from certsym.version import __version__

api = lazy_module("certsym.api")
API = ("load_system", "generate", "barrier", "weights", "check", "refute", "write_json", "write_latex",
       "write_plot", "summary", "import_torch", "CheckResult", "GenerateResult", "RefuteResult", "LoadedSystem")
__all__ = ["__version__", *API]


def __getattr__(name):
    if name in API:
        return getattr(api, name)
    raise AttributeError(f"module 'certsym' has no attribute {name!r}")
