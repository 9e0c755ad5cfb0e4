"""The servocon version, in a module of its own: the provenance of results and the keys of the on-disk caches
need it, and importing it from the package (``servocon/__init__.py`` imports nearly everything) would make an
import circle."""

__version__ = "0.1.0"
