"""Typed errors of the pure library: each names what is wrong, so a shell can report it in one line."""

import math
from collections.abc import Mapping


class VtrackError(ValueError):
    """Base of every error the library raises on bad input."""


class NonFiniteError(VtrackError):
    """A measurement or parameter was NaN or infinite."""


class TrajectoryError(VtrackError):
    """A trajectory is empty, non-monotonic, inconsistent (Eqs. 8-10) or beyond the vehicle's limits."""


class InfeasibleError(VtrackError):
    """The altered heading of paper Eq. 11 has no solution: |x_o' omega| >= V."""


def require_positive(what: str, values: Mapping[str, float], error: type[ValueError] = VtrackError) -> None:
    """Raise `error` naming the first of `values` that is not finite and > 0.

    The one check behind every configuration and parameter object: "<what> <name> must be ...".
    """
    for name, value in values.items():
        if not (math.isfinite(value) and value > 0.0):
            raise error(f"{what} {name} must be finite and > 0, got {value!r}".lstrip())
