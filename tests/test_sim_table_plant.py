"""The table plant (second plant family) and its plant tables: the virtual robot it realises, its
symmetries, bad tables refused with the row and column, and the same simulator interface."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from bridge.config import load_config
from harness.benchrun import wait_and_upload
from harness.lockstep import TRUTH_KEYS, Lockstep
from sim.crawlers import BRIDGE_CONFIGS, CRAWLERS
from sim.errors import PlantTableError, SimConfigError
from sim.identify import GENTLE, TIGHT, steady_virtual_robot
from sim.plant_table import PLANTS_DIR, belts_of_turn, load_plant_table, parse_plant_table, robot_from_slips
from sim.scenarios import scenario
from sim.simulator import SimConfig
from sim.truth import TRUTH_COLUMNS
from tests.test_sim_cli import port, read_truth, run_cli, start
from vtrack.payload import trajectory_to_payload
from vtrack.vehicle import DEFAULT_VEHICLE, LARGE_VEHICLE

GAUGE = DEFAULT_VEHICLE.gauge
TABLE = """\
# a test table
ground,radius,speed,x_o,y_o,tread
concrete,0.0,0.2,0.00,0.00,0.40
concrete,0.5,0.2,0.04,-0.02,0.30
concrete,0.0,0.4,0.00,0.00,0.44
concrete,0.5,0.4,0.06,-0.02,0.34
"""


def table_config(tmp_path: Path, text: str = TABLE, **overrides: object) -> SimConfig:
    path = tmp_path / "plant.csv"
    path.write_text(text)
    return SimConfig(plant="table", plant_table=str(path), **overrides)  # type: ignore[arg-type]


def test_interpolates_the_grid_bilinearly_and_holds_its_ends() -> None:
    table = parse_plant_table(TABLE, "test", GAUGE).ground("concrete")
    assert table.at(0.25, 0.3) == pytest.approx((0.025, -0.01, 0.37))
    assert table.at(2.0, 0.1) == pytest.approx((0.04, -0.02, 0.30))  # beyond both ends: the corner


def test_the_true_motion_realises_the_table_robot_paper_eq_6(tmp_path: Path) -> None:
    v_l, v_r = belts_of_turn(0.25, 0.3, GAUGE)
    robot = steady_virtual_robot(table_config(tmp_path), v_l, v_r)
    print(f"belts {v_l:.3f}/{v_r:.3f} m/s: {robot}")
    assert (robot.x, robot.y, robot.tread) == pytest.approx((0.025, -0.01, 0.37), abs=1e-6)


def test_right_turns_mirror_y_and_reversing_mirrors_x(tmp_path: Path) -> None:
    config = table_config(tmp_path)
    v_l, v_r = belts_of_turn(0.25, 0.3, GAUGE)
    right = steady_virtual_robot(config, v_r, v_l)
    back = steady_virtual_robot(config, -v_l, -v_r)
    assert (right.x, right.y, right.tread) == pytest.approx((0.025, 0.01, 0.37), abs=1e-6)
    assert (back.x, back.y, back.tread) == pytest.approx((-0.025, -0.01, 0.37), abs=1e-6)


def test_a_forward_cog_moves_the_virtual_centre_forward_by_the_offset(tmp_path: Path) -> None:
    vehicle = dataclasses.replace(DEFAULT_VEHICLE, cog_offset=0.03)
    v_l, v_r = belts_of_turn(0.25, 0.3, GAUGE)
    robot = steady_virtual_robot(table_config(tmp_path, vehicle=vehicle), v_l, v_r)
    assert robot.x == pytest.approx(0.055, abs=1e-6)


def test_the_slip_form_gives_focchis_kinematics() -> None:
    # 10 % inner slip, 20 % outer, side slip -0.1 rad: paper Eq. 6 of the tracks' speeds
    x_o, y_o, tread = robot_from_slips(0.5, 0.3, -0.1, 0.1, 0.2, GAUGE)
    v_l, v_r = belts_of_turn(0.5, 0.3, GAUGE)
    t_l, t_r = 0.9 * v_l, 0.8 * v_r
    omega = (t_r - t_l) / GAUGE
    v = 0.5 * (t_l + t_r)
    assert (x_o, y_o, tread) == pytest.approx((v * math.tan(0.1) / omega, (2 * v - v_l - v_r) / (2 * omega),
                                               (v_r - v_l) / omega))
    text = "ground,radius,speed,side_slip,slip_inner,slip_outer\nsand,0.5,0.3,-0.1,0.1,0.2\n"
    parsed = parse_plant_table(text, "t", GAUGE).ground("dry_sand")
    assert parsed.at(0.5, 0.3) == pytest.approx((x_o, y_o, tread))


@pytest.mark.parametrize(("text", "says"), [
    ("ground,radius,speed,x_o,tread\nconcrete,0,0.3,0,0.3\n", "missing column(s) y_o"),
    ("ground,speed,x_o,y_o,tread\nconcrete,0.3,0,0,0.3\n", "missing column(s) radius"),
    ("ground,radius,speed,x_o,y_o,tread,z\nconcrete,0,0.3,0,0,0.3,1\n", "unexpected or repeated column(s) z"),
    (TABLE.replace("concrete,0.5,0.2", "concrete,0.0,0.2"), "row 4, column 'radius': radii must increase"),
    (TABLE.replace("0.04,-0.02,0.30", "nan,-0.02,0.30"), "row 4, column 'x_o': must be finite"),
    (TABLE.replace("0.04,-0.02,0.30", "0.04,-0.02,inf"), "row 4, column 'tread': must be finite"),
    (TABLE.replace("0.04,-0.02,0.30", "0.04,-0.02,-0.3"), "row 4, column 'tread': the virtual tread must be "
                                                          "positive"),
    (TABLE.replace("0.04,-0.02,0.30", "0.04,-0.02,abc"), "row 4, column 'tread': not a number"),
    (TABLE.replace("concrete,0.5,0.4", "concrete,0.6,0.4"), "row 5, column 'radius': every speed of a ground "
                                                            "needs the same radii"),
    (TABLE.replace("concrete,0.5,0.2", "mud,0.5,0.2"), "row 4, column 'ground': unknown ground 'mud'"),
    ("ground,radius,speed,side_slip,slip_inner,slip_outer\nconcrete,0.5,0.3,-0.1,1.2,0.2\n",
     "row 2, column 'slip_inner': a track slip must lie in 0..1"),
    ("ground,radius,speed,side_slip,slip_inner,slip_outer\nconcrete,0.5,0.3,-0.1,0.1,-0.2\n",
     "row 2, column 'slip_outer': a track slip must lie in 0..1"),
    ("ground,radius,speed,side_slip,slip_inner,slip_outer\nconcrete,0.5,0.3,-0.1,0.0,0.9\n",
     "row 2, column 'slip_outer': these slips turn the body against the belts"),
    ("# only a comment\n", "no header line"),
])
def test_bad_tables_are_refused_naming_the_row_and_column(text: str, says: str) -> None:
    with pytest.raises(PlantTableError) as info:
        parse_plant_table(text, "t.csv", GAUGE)
    assert says in str(info.value)
    assert "\n" not in str(info.value)


def test_the_cli_refuses_a_bad_table_with_one_line_and_exit_2(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text(TABLE.replace("concrete,0.5,0.2", "concrete,0.0,0.2"))
    result = run_cli("--plant", "table", "--plant-table", str(bad))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "row 4, column 'radius': radii must increase" in lines[0], lines


def test_a_ground_the_table_lacks_and_a_slope_are_refused(tmp_path: Path) -> None:
    with pytest.raises(SimConfigError, match="no rows for ground 'dry_sand'"):
        table_config(tmp_path, ground="dry_sand")
    with pytest.raises(SimConfigError, match="no slope model"):
        table_config(tmp_path, slope_deg=5.0)
    with pytest.raises(SimConfigError, match="not found"):
        SimConfig(plant="table", plant_table="atlantis")
    with pytest.raises(SimConfigError, match="unknown plant 'magic'; valid plants: wong, table"):
        SimConfig(plant="magic")


@pytest.mark.parametrize("name", sorted(p.stem for p in PLANTS_DIR.glob("*.csv")))
def test_every_packaged_table_loads_for_both_crawlers_and_covers_every_scenario_ground(name: str) -> None:
    for vehicle, _ in CRAWLERS.values():
        table = load_plant_table(name, vehicle.gauge)
        assert {"concrete", "packed_dirt", "grass", "dry_sand"} <= set(table.grounds)


def test_published_table_follows_the_trends() -> None:
    """T' grows as the radius shrinks and on softer ground; x_o' grows with curvature (beyond a spin)."""
    config = SimConfig(plant="table", plant_table="published")
    concrete_tight = steady_virtual_robot(config, *TIGHT)
    concrete_gentle = steady_virtual_robot(config, *GENTLE)
    sand_tight = steady_virtual_robot(dataclasses.replace(config, ground="dry_sand"), *TIGHT)
    print(f"published: concrete tight {concrete_tight}, gentle {concrete_gentle}; sand tight {sand_tight}")
    assert concrete_tight.tread > concrete_gentle.tread
    assert sand_tight.tread >= 1.25 * concrete_tight.tread
    assert concrete_tight.x > concrete_gentle.x > 0.0


def test_lockstep_runs_the_table_plant_and_returns_the_true_virtual_robot() -> None:
    sc = scenario("circle")
    config = sc.sim_config(0, plant="table", plant_table="published")
    with Lockstep(config, transport="direct") as lockstep:
        start = wait_and_upload(lockstep, trajectory_to_payload(sc.trajectory()), 5.0)
        result = lockstep.run(start + 3.0)
    assert set(result.truth) == set(TRUTH_KEYS)
    turning = result.tracked & (result.t > result.t[result.tracked][0] + 1.0)
    tread = result.truth["tread"][turning]
    assert tread.size and all(math.isfinite(v) for v in tread)
    assert tread.mean() == pytest.approx(1.44 * GAUGE, rel=0.03)  # the table's chi at the circle's radius


def test_the_large_crawler_has_a_matching_vehicle_service_configuration() -> None:
    config = load_config(BRIDGE_CONFIGS["large"])
    assert config.vehicle == LARGE_VEHICLE
    assert CRAWLERS["large"][0] == LARGE_VEHICLE
    robot = steady_virtual_robot(scenario("circle").sim_config(0, crawler="large"), *TIGHT)
    print(f"large crawler, concrete, tight turn: {robot}, T'/gauge {robot.tread / LARGE_VEHICLE.gauge:.3f}")
    assert 1.1 < robot.tread / LARGE_VEHICLE.gauge < 2.5


@pytest.mark.slow
def test_vtrack_sim_runs_the_table_plant_on_the_large_crawler_and_writes_the_true_virtual_robot(
        tmp_path: Path) -> None:
    truth = tmp_path / "truth.csv"
    proc = start(port(2), truth, "--plant", "table", "--plant-table", "wong", "--vehicle", "large",
                 "--ground", "sand", "--duration", "1.0")
    try:
        assert proc.wait(timeout=120) == 0, proc.stderr.read() if proc.stderr else ""
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = read_truth(truth)
    assert list(rows[0]) == list(TRUTH_COLUMNS) and rows[-1]["ground"] == "dry_sand"
    assert all(r["tread"] == "nan" for r in rows)  # standing still: the virtual robot is unobservable
