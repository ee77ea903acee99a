"""Skyring command-line entry points (``skyring ...``)."""

__version__ = "0.1.0"
