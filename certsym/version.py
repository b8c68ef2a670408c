"""The version of certsym, recorded in every certificate's meta.generator."""

__version__ = "0.1.0"
