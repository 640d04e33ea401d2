"""How the run's recording looks in the rerun viewer (docs/recording.md): the default blueprint, the
fixed colours and names of every plotted series, and the static scene (vehicle outline, ground, legend).

The map is a 3D view seen from above with z up, so REP-103 data reads as on paper (x right, y up, a
counter-clockwise turn drawn counter-clockwise), with a 1 m grid. Paths grow with the time cursor (one
short segment per cycle, shown from the start up to the cursor); the vehicle, its heading and the
centre-to-O' segment are drawn at the cursor time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from recording.layout import TIMELINE
from recording.records import GroundRegion
from vtrack.vehicle import VehicleParams

Bounds = tuple[float, float, float, float]  # xmin, ymin, xmax, ymax (m, world frame)

# The map's paths: entity, legend name, colour, line width (ui points).
PATHS: tuple[tuple[str, str, tuple[int, int, int], float], ...] = (
    ("world/path/desired", "desired", (235, 235, 235), 2.5),
    ("world/path/estimate", "estimate", (70, 160, 255), 1.5),
    ("world/path/truth", "truth", (255, 150, 30), 1.5),
    ("world/path/virtual_centre", "O'", (230, 80, 230), 1.0),
)
# Heights on the map (m), so that what matters is drawn on top: ground, desired, the paths at z = 0,
# the vehicle.
GROUND_Z, DESIRED_Z, VEHICLE_Z = -0.02, -0.005, 0.01
GROWING_PATHS = tuple(entity for entity, *_ in PATHS[1:])  # one segment per cycle
VEHICLE_COLOUR = (255, 220, 40)
GROUND_COLOURS = {"concrete": (72, 72, 78), "dry_sand": (125, 102, 52), "grass": (40, 90, 45),
                  "packed_dirt": (95, 72, 50)}
_OTHER_GROUND = (60, 70, 95)

# Every plotted series: entity -> (legend name, colour). Lines unless listed in POINT_SERIES.
SERIES: dict[str, tuple[str, tuple[int, int, int]]] = {
    "error/position_cm": ("|position|", (255, 255, 255)),
    "error/x_cm": ("x (along the body)", (70, 160, 255)),
    "error/y_cm": ("y (across the body)", (255, 150, 30)),
    "error/heading_deg": ("heading", (240, 90, 90)),
    "virtual/predicted/x_cm": ("x_o' predicted", (70, 160, 255)),
    "virtual/predicted/y_cm": ("y_o' predicted", (255, 150, 30)),
    "virtual/measured/x_cm": ("x_o' measured (Eq. 6)", (120, 170, 220)),
    "virtual/measured/y_cm": ("y_o' measured (Eq. 6)", (220, 170, 110)),
    "virtual/predicted/tread_cm": ("T' predicted", (120, 220, 120)),
    "virtual/measured/tread_cm": ("T' measured (Eq. 6)", (150, 200, 150)),
    "belt/cmd/left": ("left commanded", (70, 160, 255)),
    "belt/cmd/right": ("right commanded", (255, 150, 30)),
    "belt/speed/left": ("left measured", (150, 200, 255)),
    "belt/speed/right": ("right measured", (255, 205, 140)),
    "sphere/beta": ("beta", (70, 160, 255)),
    "sphere/gamma": ("gamma", (255, 150, 30)),
    "velocity/v_ox": ("v_x", (70, 160, 255)),
    "velocity/v_oy": ("v_y", (255, 150, 30)),
    "velocity/omega": ("omega", (120, 220, 120)),
    "pose/x": ("x estimate", (70, 160, 255)),
    "pose/y": ("y estimate", (120, 220, 120)),
    "truth/x": ("x truth", (255, 150, 30)),
    "truth/y": ("y truth", (240, 90, 90)),
    "desired/x": ("x desired", (200, 200, 200)),
    "desired/y": ("y desired", (150, 150, 150)),
    "pose/theta": ("estimate", (70, 160, 255)),
    "truth/theta": ("truth", (255, 150, 30)),
    "desired/theta": ("desired", (200, 200, 200)),
    "truth/velocity/vx": ("v_x", (70, 160, 255)),
    "truth/velocity/vy": ("v_y", (255, 150, 30)),
    "truth/velocity/omega": ("omega", (120, 220, 120)),
    "truth/belt/left": ("left belt", (150, 200, 255)),
    "truth/belt/right": ("right belt", (255, 205, 140)),
    "loop/period_ms": ("period", (70, 160, 255)),
    "loop/latency_ms": ("latency", (255, 150, 30)),
}
POINT_SERIES = frozenset({"virtual/measured/x_cm", "virtual/measured/y_cm", "virtual/measured/tread_cm"})
# The virtual robot's plot ranges (cm): Eq. 6 is ill-conditioned while the vehicle barely turns (the
# first cycles give metres), so the axes are fixed around what a crawler can have.
VIRTUAL_CENTRE_RANGE_CM = (-20.0, 20.0)
TREAD_RANGE_CM = (0.0, 80.0)


def blueprint(bounds: Bounds | None = None,
              error_extent_cm: tuple[float, float] | None = None) -> rrb.Blueprint:
    """The layout the viewer opens on: the map, events; errors, states, virtual robot; detail tabs.

    `bounds` (the desired paths' extent) places the map's eye straight above their middle; without it
    the viewer frames the scene itself. `error_extent_cm` (the errors' extent) sets the position-error
    axis to whole centimetres around it, at least -1 to 1 cm.
    """
    def plot(name: str, origin: str, unit_range: tuple[float, float] | None = None, **kw: object) -> rrb.View:
        axis = None if unit_range is None else rrb.ScalarAxis(range=unit_range)
        return rrb.TimeSeriesView(name=name, origin=origin, axis_y=axis,
                                  plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop), **kw)

    grow = rrb.VisibleTimeRanges(timeline=TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.cursor_relative())
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial3DView(name="map (x right, y up, 1 m grid)", origin="world",
                                  line_grid=rrb.LineGrid3D(visible=True, spacing=1.0,
                                                           plane=rr.components.Plane3D.XY,
                                                           color=(110, 110, 110, 160), stroke_width=1.0),
                                  eye_controls=_eye(bounds),
                                  overrides={entity: grow for entity in GROWING_PATHS}),
                rrb.TextLogView(name="events and ground (truth)", origin="/",
                                contents=["/events", "/truth/ground"]),
                row_shares=[4, 1],
            ),
            rrb.Vertical(
                plot("position error [cm] (body frame)", "error", _whole(error_extent_cm),
                     contents=["error/x_cm", "error/y_cm", "error/position_cm"]),
                plot("heading error [deg]", "error", contents=["error/heading_deg"]),
                rrb.StateTimelineView(name="state", origin="/", contents=["/state/name"]),
                rrb.Horizontal(
                    plot("virtual centre O' [cm] (body frame)", "virtual", VIRTUAL_CENTRE_RANGE_CM,
                         contents=[f"virtual/{kind}/{axis}" for kind in ("measured", "predicted")
                                   for axis in ("x_cm", "y_cm")]),
                    plot("virtual tread T' [cm]", "virtual", TREAD_RANGE_CM,
                         contents=["virtual/measured/tread_cm", "virtual/predicted/tread_cm"]),
                ),
                rrb.Tabs(
                    plot("belts [m/s]", "belt"),
                    plot("heading [rad] (unwrapped)", "/", contents=["pose/theta", "truth/theta",
                                                                    "desired/theta"]),
                    plot("position [m]", "/", contents=["pose/x", "pose/y", "truth/x", "truth/y",
                                                        "desired/x", "desired/y"]),
                    plot("velocity estimate [m/s, rad/s]", "velocity"),
                    plot("sphere-AR [rad]", "sphere"),
                    plot("loop [ms]", "loop"),
                    plot("truth velocity and belts [m/s, rad/s]", "truth",
                         contents=["truth/velocity/**", "truth/belt/**"]),
                ),
                row_shares=[3, 2, 1, 3, 3],
            ),
            column_shares=[5, 6],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


def _whole(extent: tuple[float, float] | None) -> tuple[float, float] | None:
    if extent is None:
        return None
    return float(min(-1.0, math.floor(extent[0]))), float(max(1.0, math.ceil(extent[1])))


def _eye(bounds: Bounds | None) -> rrb.EyeControls3D | None:
    """Straight down on the middle of `bounds` from high enough to see all of it (y up on screen)."""
    if bounds is None:
        return None
    xmin, ymin, xmax, ymax = bounds
    cx, cy = 0.5 * (xmin + xmax), 0.5 * (ymin + ymax)
    height = 1.25 * max(xmax - xmin, ymax - ymin, 1.0) / (2.0 * math.tan(math.radians(27.5)))
    return rrb.EyeControls3D(kind=rrb.Eye3DKind.Orbital, position=(cx, cy, height), look_target=(cx, cy, 0.0),
                             eye_up=(0.0, 1.0, 0.0))


def log_static_scene(rec: rr.RecordingStream, vehicle: VehicleParams) -> None:
    """World axes (z up), the series' names and colours, the paths' styles and the vehicle outline."""
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    for entity, (name, colour) in SERIES.items():
        style = rr.SeriesPoints(colors=[colour], names=[name], marker_sizes=[1.0]) \
            if entity in POINT_SERIES else rr.SeriesLines(colors=[colour], names=[name], widths=[1.5])
        rec.log(entity, style, static=True)
    for entity, name, colour, width in PATHS:
        rec.log(entity, rr.LineStrips3D.from_fields(colors=[colour], radii=rr.Radius.ui_points([width]),
                                                    labels=[name], show_labels=False), static=True)
    rec.log("world/vehicle/outline", rr.LineStrips3D(_outline(vehicle), colors=[VEHICLE_COLOUR],
                                                     radii=rr.Radius.ui_points([1.5])), static=True)
    rec.log("world/vehicle/heading", rr.Arrows3D(vectors=[(0.8 * vehicle.track_length, 0.0, 0.0)],
                                                 colors=[VEHICLE_COLOUR], radii=rr.Radius.ui_points([3.0])),
            static=True)
    o_prime = rr.LineStrips3D.from_fields(colors=[PATHS[3][2]], radii=rr.Radius.ui_points([1.5]))
    rec.log("world/vehicle/o_prime", o_prime, static=True)


def _outline(vehicle: VehicleParams) -> list[np.ndarray]:
    """The two tracks' footprints in the body frame (closed rectangles, z = 0)."""
    half_l, half_w = 0.5 * vehicle.track_length, 0.5 * vehicle.track_width
    strips = []
    for y in (0.5 * vehicle.gauge, -0.5 * vehicle.gauge):
        corners = [(-half_l, y - half_w), (half_l, y - half_w), (half_l, y + half_w), (-half_l, y + half_w)]
        strips.append(np.array([(cx, cy, 0.0) for cx, cy in [*corners, corners[0]]]))
    return strips


def log_map(rec: rr.RecordingStream, bounds: Bounds, default_ground: str | None,
            regions: Sequence[GroundRegion]) -> None:
    """Static: the ground under `bounds` (the default ground, then each region clipped to it) and a
    legend of the paths in the map's top-left corner. Logged again when the bounds grow."""
    xmin, ymin, xmax, ymax = bounds
    window = ((xmin, ymin), (xmax, ymin), (xmax, ymax), (xmin, ymax))
    layers = [] if default_ground is None else [GroundRegion(default_ground, default_ground, window)]
    layers += [GroundRegion(r.name, r.ground, clipped) for r in regions
               if len(clipped := clip_polygon(r.polygon, bounds)) >= 3]
    rec.log("world/ground", rr.Clear(recursive=True), static=True)
    for i, layer in enumerate(layers):
        colour = GROUND_COLOURS.get(layer.ground, _OTHER_GROUND)
        z = GROUND_Z + 0.001 * i  # later regions lie on top
        ring = np.array([(x, y, z) for x, y in layer.polygon])
        if _convex(layer.polygon):  # filled (a fan of triangles); a concave region gets its outline only
            triangles = [(0, k, k + 1) for k in range(1, len(ring) - 1)]
            rec.log(f"world/ground/{i}", rr.Mesh3D(vertex_positions=ring, triangle_indices=triangles,
                                                   vertex_colors=[colour] * len(ring)), static=True)
        else:
            rec.log(f"world/ground/{i}", rr.LineStrips3D([np.vstack([ring, ring[:1]])], colors=[colour],
                                                         radii=rr.Radius.ui_points([2.0])), static=True)
        centre = ring.mean(axis=0)
        rec.log(f"world/ground/{i}/name", rr.Points3D([centre], labels=[layer.ground], colors=[colour],
                                                      radii=rr.Radius.ui_points([0.1])), static=True)
    _log_legend(rec, bounds)


def _convex(polygon: Sequence[tuple[float, float]]) -> bool:
    p = np.asarray(polygon, dtype=float)
    d = np.roll(p, -1, axis=0) - p
    cross = d[:, 0] * np.roll(d, -1, axis=0)[:, 1] - d[:, 1] * np.roll(d, -1, axis=0)[:, 0]
    return bool(np.all(cross >= -1e-12) or np.all(cross <= 1e-12))


def _log_legend(rec: rr.RecordingStream, bounds: Bounds) -> None:
    xmin, _, xmax, ymax = bounds
    length = 0.08 * max(xmax - xmin, 1.0)
    for k, (entity, name, colour, width) in enumerate(PATHS):
        y = ymax - (0.05 + 0.07 * k) * max(xmax - xmin, 1.0)
        x0 = xmin + 0.03 * max(xmax - xmin, 1.0)
        rec.log(f"world/legend/{entity.rsplit('/', 1)[1]}",
                rr.LineStrips3D([[(x0, y, 0.01), (x0 + length, y, 0.01)]], colors=[colour],
                                radii=rr.Radius.ui_points([width + 1.0]), labels=[name], show_labels=True),
                static=True)


def clip_polygon(polygon: Sequence[tuple[float, float]], bounds: Bounds) -> list[tuple[float, float]]:
    """`polygon` clipped to the box `bounds` (Sutherland-Hodgman; a convex polygon stays convex)."""
    xmin, ymin, xmax, ymax = bounds
    edges = ((0, xmin, 1.0), (0, xmax, -1.0), (1, ymin, 1.0), (1, ymax, -1.0))  # axis, limit, inside side
    points = [(float(x), float(y)) for x, y in polygon]
    for axis, limit, side in edges:
        if not points:
            break
        out: list[tuple[float, float]] = []
        for a, b in zip(points, points[1:] + points[:1], strict=True):
            a_in, b_in = side * (a[axis] - limit) >= 0.0, side * (b[axis] - limit) >= 0.0
            if a_in:
                out.append(a)
            if a_in != b_in:
                s = (limit - a[axis]) / (b[axis] - a[axis])
                out.append((a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1])))
        points = out
    return points


def path_bounds(paths: Sequence[np.ndarray], margin: float = 0.4) -> Bounds:
    """The box around every desired path, `margin` metres wider on each side."""
    xy = np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in paths])
    return (float(xy[:, 0].min() - margin), float(xy[:, 1].min() - margin),
            float(xy[:, 0].max() + margin), float(xy[:, 1].max() + margin))
