"""vtrack: trajectory tracking for slipping tracked vehicles (Kurisu et al.), as a pure library.

Nothing in this package does I/O, and it imports none of the packages above it (docs/architecture.md).
"""

__version__ = "0.1.0"
