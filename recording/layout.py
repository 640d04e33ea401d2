"""The names a run recording's writers (the vehicle service, `vtrack demo`, `vtrack-sim`'s truth) and its
reader (`vtrack review`) must agree on, with no import beyond the standard library at import: the reader
needs neither rerun nor the service's run-time packages. Entity paths and units are docs/recording.md's.
"""

from __future__ import annotations

from typing import Any

APPLICATION_ID = "vtrack"
"""rerun's application id of a run recording: what the reader takes for a vtrack run."""
TIMELINE = "vehicle_time"
"""The timeline every sample is logged on: the vehicle's clock (a duration since the service started)."""


def strips_column(strips: Any) -> Any:
    """A rerun LineStrips3D column of one strip per row from an (n, points, 3) array (the paths' layout:
    one segment per sample)."""
    import numpy as np
    import rerun as rr

    strips = np.asarray(strips, dtype=np.float32)  # an array: rerun's fast path, not one strip at a time
    return rr.LineStrips3D.columns(strips=strips).partition(np.ones(len(strips), dtype=int))
