"""Typed errors of the pure library: each names what is wrong, so a shell can report it in one line."""


class VtrackError(ValueError):
    """Base of every error the library raises on bad input."""


class NonFiniteError(VtrackError):
    """A measurement or parameter was NaN or infinite."""


class TrajectoryError(VtrackError):
    """A trajectory is empty, non-monotonic, inconsistent (Eqs. 8-10) or beyond the vehicle's limits."""


class InfeasibleError(VtrackError):
    """The altered heading of paper Eq. 11 has no solution: |x_o' omega| >= V."""
