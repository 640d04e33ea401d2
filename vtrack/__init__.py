"""vtrack: trajectory tracking for slipping tracked vehicles (Kurisu et al.), as a pure library.

Nothing in this package does I/O except :mod:`vtrack.cli` (the ground-station commands).
"""

__version__ = "0.1.0"
