"""Typed errors of the simulator: bad configuration is refused with a sentence naming the problem."""

from vtrack.errors import VtrackError


class SimConfigError(VtrackError):
    """A simulator parameter, ground name, ground map or fault specification is invalid."""
