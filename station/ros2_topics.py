"""A run's recording (and its CAN log) as ROS 2 messages of standard types, topic by topic, in vehicle time:
the table of docs/recording.md, "In Foxglove and ROS 2".

Messages are plain dicts in the field layout of the ROS 2 interfaces (common_interfaces, rcl_interfaces,
tf2_msgs, ros2 can_msgs), for a ROS 2 serialiser (station.mcap_file). Frames follow REP-105: `odom` is the
world frame of the recording (REP-103, x forward at the start), `base_link` the vehicle centre (x forward,
y left). Stamps are the vehicle's clock (`vehicle_time`, seconds since the service started) as a ROS time.
Each topic's stream is in time order; `run_messages` merges them.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Iterable, Iterator
from typing import Any

import can
import numpy as np

from firmware_protocol.codec import FrameError, decode_frame
from firmware_protocol.messages import BridgeState, ImuAccel, ImuGyro, OdomPose
from station.recording import Recording, Series

ODOM = "odom"
BASE_LINK = "base_link"
NODE = "vtrack_bridge"  # the name on /rosout and /diagnostics: the vehicle service
PATH_PERIOD_S = 1.0  # a growing path is published once per second of vehicle time, and at its last sample
PATH_POSES_MAX = 1000  # ... its intermediate messages thinned to this many poses (the last: every pose)
VIRTUAL_LABEL = "x_o,y_o,tread"  # paper Eq. 6's virtual robot, metres, body frame
BELT_LAYOUT = (("cmd,speed", 2, 4), ("left,right", 2, 2))  # (label, size, stride): row-major 2 x 2, m/s

TOPICS: dict[str, str] = {
    "/vtrack/path/desired": "nav_msgs/msg/Path",
    "/vtrack/path/estimate": "nav_msgs/msg/Path",
    "/vtrack/path/truth": "nav_msgs/msg/Path",
    "/odom": "nav_msgs/msg/Odometry",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/vtrack/virtual/o_prime": "geometry_msgs/msg/PointStamped",
    "/vtrack/virtual/predicted": "std_msgs/msg/Float64MultiArray",
    "/vtrack/virtual/predicted_std": "std_msgs/msg/Float64MultiArray",
    "/vtrack/virtual/measured": "std_msgs/msg/Float64MultiArray",
    "/vtrack/belts": "std_msgs/msg/Float64MultiArray",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/rosout": "rcl_interfaces/msg/Log",
    "/imu": "sensor_msgs/msg/Imu",
    "/vtrack/pose_fix": "geometry_msgs/msg/PoseStamped",
    "/from_can_bus": "can_msgs/msg/Frame",
    "/to_can_bus": "can_msgs/msg/Frame",
}
"""Every topic an export can hold, with its ROS 2 type (docs/recording.md says why each)."""

Message = tuple[int, str, dict[str, Any]]
"""(vehicle time in ns, topic, message)."""

_LOG_LEVELS = {"DEBUG": 10, "INFO": 20, "WARN": 30, "ERROR": 40, "FATAL": 50}  # rcl_interfaces/msg/Log
_DIAGNOSTIC_LEVELS = {BridgeState.STOPPED: 1, BridgeState.FAULT: 2}  # WARN, ERROR; the others OK (0)
_UNKNOWN_COVARIANCE = [0.0] * 36  # all zeros: unknown (as sensor_msgs/Imu defines it); none is recorded


def nanoseconds(t: float) -> int:
    """Vehicle time (s) to integer ns: exact for what rerun stored (ns) and read back as ns / 1e9."""
    return round(t * 1e9)


def stamp(t_ns: int) -> dict[str, int]:
    """builtin_interfaces/Time."""
    sec, nanosec = divmod(t_ns, 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def _header(t_ns: int, frame_id: str) -> dict[str, Any]:
    return {"stamp": stamp(t_ns), "frame_id": frame_id}


def _pose(x: float, y: float, theta: float) -> dict[str, Any]:
    """geometry_msgs/Pose on the ground plane, heading theta about z."""
    return {"position": {"x": x, "y": y, "z": 0.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * theta), "w": math.cos(0.5 * theta)}}


def _aligned(series: dict[str, Series], names: Iterable[str]) -> tuple[np.ndarray, np.ndarray]:
    """(times, one column per entity) at the times every named scalar series has (ns); empty when one is
    missing. The per-cycle entities of one record share their times; this also holds for a file cut between
    them."""
    parts = [series.get(name) for name in names]
    if any(p is None for p in parts):
        return np.empty(0, dtype=np.int64), np.empty((0, len(parts)))
    times = [np.round(p.t * 1e9).astype(np.int64) for p in parts]  # type: ignore[union-attr]
    common = times[0]
    for t in times[1:]:
        common = np.intersect1d(common, t)
    columns = []
    for p, t in zip(parts, times, strict=True):
        index = np.searchsorted(t, common)
        values = np.array([v if isinstance(v, int | float) else math.nan for v in p.values],  # type: ignore[union-attr]
                          dtype=float)
        columns.append(values[index])
    return common, np.column_stack(columns) if columns else np.empty((0, 0))


def _multi_array(values: Iterable[float], layout: tuple[tuple[str, int, int], ...]) -> dict[str, Any]:
    dims = [{"label": label, "size": size, "stride": stride} for label, size, stride in layout]
    return {"layout": {"dim": dims, "data_offset": 0},
            "data": [float(v) for v in values]}


def _path_message(t_ns: int, times: np.ndarray, poses: np.ndarray) -> dict[str, Any]:
    return {"header": _header(t_ns, ODOM),
            "poses": [{"header": _header(int(t), ODOM), "pose": _pose(*row)} for t, row in zip(times, poses,
                                                                                                 strict=True)]}


def growing_path(topic: str, times: np.ndarray, poses: np.ndarray) -> Iterator[Message]:
    """A path as it grows: once per PATH_PERIOD_S every pose so far (thinned to PATH_POSES_MAX), then every
    pose at the last sample."""
    if times.size == 0:
        return
    step = nanoseconds(PATH_PERIOD_S)
    for due in range(int(times[0]) + step, int(times[-1]), step):
        n = int(np.searchsorted(times, due, side="right"))
        keep = np.unique(np.append(np.linspace(0, n - 1, min(n, PATH_POSES_MAX)).astype(int), n - 1))
        yield int(times[n - 1]), topic, _path_message(int(times[n - 1]), times[keep], poses[keep])
    yield int(times[-1]), topic, _path_message(int(times[-1]), times, poses)


def desired_paths(series: Series | None) -> Iterator[Message]:
    """Each accepted trajectory's path at its start, headed along its tangent (the heading a consistent
    trajectory has, paper Eq. 10), every point stamped with the start."""
    if series is None:
        return
    for t, strips in zip(series.t, series.values, strict=True):
        if not strips:
            continue
        xy = np.asarray(strips[0], dtype=float)[:, :2]  # z is the map's drawing offset, not a height
        d = np.diff(xy, axis=0)
        heading = np.arctan2(d[:, 1], d[:, 0]) if len(d) else np.zeros(0)
        heading = np.append(heading, heading[-1] if len(heading) else 0.0)
        t_ns = nanoseconds(float(t))
        poses = np.column_stack([xy, heading])
        yield t_ns, "/vtrack/path/desired", _path_message(t_ns, np.full(len(xy), t_ns), poses)


def _odometry(times: np.ndarray, rows: np.ndarray) -> Iterator[Message]:
    for t, (x, y, theta, v_ox, v_oy, omega) in zip(times, rows, strict=True):
        t_ns = int(t)
        yield t_ns, "/odom", {
            "header": _header(t_ns, ODOM), "child_frame_id": BASE_LINK,
            "pose": {"pose": _pose(x, y, theta), "covariance": _UNKNOWN_COVARIANCE},
            "twist": {"twist": {"linear": {"x": v_ox, "y": v_oy, "z": 0.0},  # in base_link, as Odometry wants
                                "angular": {"x": 0.0, "y": 0.0, "z": omega}},
                      "covariance": _UNKNOWN_COVARIANCE}}


def _transforms(times: np.ndarray, rows: np.ndarray) -> Iterator[Message]:
    for t, (x, y, theta) in zip(times, rows, strict=True):
        t_ns = int(t)
        pose = _pose(x, y, theta)
        yield t_ns, "/tf", {"transforms": [{
            "header": _header(t_ns, ODOM), "child_frame_id": BASE_LINK,
            "transform": {"translation": pose["position"], "rotation": pose["orientation"]}}]}


def _o_prime(times: np.ndarray, rows: np.ndarray) -> Iterator[Message]:
    for t, (x, y) in zip(times, rows, strict=True):
        yield int(t), "/vtrack/virtual/o_prime", {"header": _header(int(t), BASE_LINK),
                                                  "point": {"x": x, "y": y, "z": 0.0}}


def _arrays(topic: str, times: np.ndarray, rows: np.ndarray,
            layout: tuple[tuple[str, int, int], ...]) -> Iterator[Message]:
    for t, row in zip(times, rows, strict=True):
        yield int(t), topic, _multi_array(row, layout)


def _state_changes(series: Series | None, hardware_id: str) -> Iterator[Message]:
    """A DiagnosticArray at each change of the service's state (FAULT is ERROR, STOPPED WARN)."""
    if series is None:
        return
    previous = None
    for t, code in zip(series.t, series.values, strict=True):
        try:
            state = BridgeState(round(code))
        except (ValueError, TypeError):
            continue
        if state == previous:
            continue
        previous = state
        t_ns = nanoseconds(float(t))
        yield t_ns, "/diagnostics", {"header": _header(t_ns, ""), "status": [{
            "level": _DIAGNOSTIC_LEVELS.get(state, 0), "name": f"{NODE}: state",
            "message": state.name, "hardware_id": hardware_id,
            "values": [{"key": "state", "value": state.name}, {"key": "code", "value": str(int(state))}]}]}


def _log(series: Series | None, name: str) -> Iterator[Message]:
    """Text logs (level, text) as rcl_interfaces/Log, the messages of /rosout."""
    if series is None:
        return
    for t, (level, text) in zip(series.t, series.values, strict=True):
        t_ns = nanoseconds(float(t))
        yield t_ns, "/rosout", {"stamp": stamp(t_ns), "level": _LOG_LEVELS.get(str(level), 20), "name": name,
                                "msg": str(text), "file": "", "function": "", "line": 0}


def recording_messages(recording: Recording) -> list[Iterator[Message]]:
    """One time-ordered stream per topic of the recording (topics without data give none)."""
    s = recording.series
    t_pose, pose = _aligned(s, ["/pose/x", "/pose/y", "/pose/theta"])
    t_odom, odom = _aligned(s, ["/pose/x", "/pose/y", "/pose/theta", "/velocity/v_ox", "/velocity/v_oy",
                                "/velocity/omega"])
    t_truth, truth = _aligned(s, ["/truth/x", "/truth/y", "/truth/theta"])
    t_belts, belts = _aligned(s, [f"/belt/{kind}/{side}" for kind in ("cmd", "speed")
                                  for side in ("left", "right")])
    virtual = {kind: _aligned(s, [f"/virtual/{kind}/{n}" for n in ("x", "y", "tread")])
               for kind in ("predicted", "predicted_std", "measured")}
    label = ((VIRTUAL_LABEL, 3, 3),)
    hardware_id = str(recording.properties.get("vehicle_id") or "")
    t_o, o_rows = virtual["predicted"]
    streams = [
        desired_paths(s.get("/world/path/desired")),
        growing_path("/vtrack/path/estimate", t_pose, pose),
        growing_path("/vtrack/path/truth", t_truth, truth),
        _odometry(t_odom, odom),
        _transforms(t_pose, pose),
        _o_prime(t_o, o_rows[:, :2] if o_rows.size else o_rows.reshape(0, 2)),
        *(_arrays(f"/vtrack/virtual/{kind}", t, rows, label) for kind, (t, rows) in virtual.items()),
        _arrays("/vtrack/belts", t_belts, belts, BELT_LAYOUT),
        _state_changes(s.get("/state"), hardware_id),
        _log(s.get("/events"), NODE),
        _log(s.get("/truth/ground"), "vtrack_sim.truth.ground"),
    ]
    return streams


def _frame(t_ns: int, msg: can.Message) -> dict[str, Any]:
    data = bytes(msg.data)[:8]
    return {"header": _header(t_ns, str(msg.channel) if msg.channel is not None else "can0"),
            "id": msg.arbitration_id, "is_rtr": bool(msg.is_remote_frame),
            "is_extended": bool(msg.is_extended_id),
            "is_error": bool(msg.is_error_frame), "dlc": msg.dlc, "data": list(data.ljust(8, b"\0"))}


def can_messages(frames: Iterable[tuple[int, can.Message]]) -> Iterator[Message]:
    """Raw frames (`/from_can_bus` received, `/to_can_bus` sent, as ros2_socketcan names them) and, decoded
    with the CAN contract, the IMU (each accelerometer frame with the latest gyro frame: the firmware sends
    the gyro's first, both every 5 ms) and the pose fixes.
    Frames in time order, (vehicle time ns, frame)."""
    gyro: ImuGyro | None = None
    for t_ns, msg in frames:
        yield t_ns, "/from_can_bus" if msg.is_rx else "/to_can_bus", _frame(t_ns, msg)
        try:
            decoded = decode_frame(msg).message
        except FrameError:
            continue  # not in the contract, or corrupt: the raw frame says all there is
        if isinstance(decoded, ImuGyro):
            gyro = decoded
        elif isinstance(decoded, ImuAccel) and gyro is not None:
            unknown = [0.0] * 9  # sensor_msgs/Imu: zeros = covariance unknown
            yield t_ns, "/imu", {
                "header": _header(t_ns, BASE_LINK), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                "orientation_covariance": [-1.0] + [0.0] * 8,  # -1: no orientation estimate
                "angular_velocity": {"x": gyro.rate_x, "y": gyro.rate_y, "z": gyro.rate_z},
                "angular_velocity_covariance": unknown,
                "linear_acceleration": {"x": decoded.accel_x, "y": decoded.accel_y, "z": decoded.accel_z},
                "linear_acceleration_covariance": unknown}
        elif isinstance(decoded, OdomPose):
            yield t_ns, "/vtrack/pose_fix", {"header": _header(t_ns, ODOM),
                                             "pose": _pose(decoded.x, decoded.y, decoded.theta)}


def run_messages(streams: Iterable[Iterator[Message]]) -> Iterator[Message]:
    """Every stream merged in time order (stable: at equal times in the order given)."""
    return heapq.merge(*streams, key=lambda m: m[0])
