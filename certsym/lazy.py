"""Modules loaded on first use, declared where the importer's imports are (so the dependency
stays visible): `certsym check` and `import certsym.checker` then load none of the generator's
libraries (cvxpy, scipy, torch), which would cost more than a second of start-up."""

import importlib.util
import sys


def lazy_module(name: str):
    """The module `name`, executed when one of its attributes is first used."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    spec.loader = importlib.util.LazyLoader(spec.loader)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
