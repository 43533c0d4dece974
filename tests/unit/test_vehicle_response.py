"""The deployed simulator's vehicle response: exact arcs by default, lag and braking limits."""

from __future__ import annotations

import numpy as np
import pytest

from swarm.core.geometry import arc
from swarm.sim.deployed import _respond

TAU = np.arange(1, 201) * 0.005  # one second in 5 ms substeps


def _go(v0: float, v_cmd: float, lag_s: float, amax: float | None):
    return _respond(np.zeros((1, 2)), np.zeros(1), np.array([v0]), np.zeros(1),
                    np.array([v_cmd]), np.zeros(1), TAU, lag_s,
                    None if amax is None else np.array([amax]))


def test_the_default_is_the_exact_unicycle():
    ps, ths, va, _ = _go(3.0, 1.0, 0.0, None)
    ref, _ = arc(np.zeros((1, 2)), np.zeros(1), np.array([1.0]), np.zeros(1), TAU)
    np.testing.assert_array_equal(ps, ref)
    assert va[0] == 1.0  # the speed changes at once


def test_a_braking_limit_stops_no_sooner_than_the_vehicle_can():
    ps, _, va, _ = _go(3.0, 0.0, 0.0, 3.0)
    assert va[0] == 0.0
    # 3 m/s at 3 m/s^2: 1 s and 1.5 m (explicit substeps: 1.4925 m)
    assert ps[-1, 0, 0] == pytest.approx(1.5, abs=0.01)
    speeds = np.diff(ps[:, 0, 0]) / 0.005
    assert np.all(np.diff(speeds) >= -3.0 * 0.005 - 1e-9)  # never faster than 3 m/s^2


def test_lag_and_limit_together_follow_the_slower_of_the_two():
    _, _, fast, _ = _go(3.0, 0.0, 0.1, None)
    _, _, capped, _ = _go(3.0, 0.0, 0.1, 3.0)
    assert fast[0] < 1e-3  # ten time constants: stopped
    assert 0.05 < capped[0] < 0.3  # braked at 3 m/s^2, then the lag's own tail
    _, _, half, _ = _respond(np.zeros((1, 2)), np.zeros(1), np.array([3.0]), np.zeros(1),
                             np.zeros(1), np.zeros(1), TAU[:100], 0.1, np.array([3.0]))
    assert half[0] == pytest.approx(1.5, abs=1e-9)  # half a second at the limit


def test_a_turn_ramp_changes_the_turn_rate_no_faster_than_it():
    # from no turn, 2 rad/s asked at once, 1 rad/s^2: 1 rad/s after a second, then 2 rad/s
    _, ths, _, wa = _respond(np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros(1),
                             np.zeros(1), np.array([2.0]), TAU, 0.0, None, np.array([1.0]))
    assert wa[0] == pytest.approx(1.0, abs=1e-9)
    assert ths[-1, 0] == pytest.approx(0.5, abs=0.01)  # the heading: the ramp's integral
    _, _, _, wa = _respond(np.zeros((1, 2)), np.zeros(1), np.zeros(1), wa, np.zeros(1),
                           np.array([2.0]), TAU, 0.0, None, np.array([1.0]))
    assert wa[0] == pytest.approx(2.0, abs=1e-9)


def test_the_mock_response_is_the_mock_vehicles():
    from mock_vehicle.cli import build_parser as mock_parser
    from mock_vehicle.dynamics import Limits
    from swarm.sim.deployed import VEHICLES
    from swarm.vehicle import flavours as fl

    mock = VEHICLES["mock"]
    assert mock.accel_limited and mock.delay_periods == 0
    # a setpoint waits up to one loop pass: ArduPilot Rover's (the slower); the PX4 rover's
    assert mock.loop_delay_s == 1.0 / fl.flavour("ardupilot-rover").loop_rate_hz({})
    assert VEHICLES["px4-rover"].loop_delay_s == 1.0 / fl.flavour("px4-rover").loop_rate_hz({})
    # ... and the simulated agents plan for it, as the agent does (Agent._plan_ahead)
    assert mock.plan_ahead_s == fl.flavour("ardupilot-rover").loop_delay_s({})
    assert mock.lag_s == Limits().lag_s == mock_parser().get_default("lag")
    from swarm.config import VehicleConfig  # the mock's own turn ramp is the scenario default
    assert Limits().max_turn_accel_rad_s2 == VehicleConfig().max_turn_accel_rad_s2


def test_a_px4_rovers_bearing_builds_its_turn_at_the_slew_and_drops_at_once():
    """Response.bearing_gain (docs/vehicle.md, PX4 rovers): the yaw setpoint slews to the bearing
    at the turn-rate limit, the yaw controller asks gain x (setpoint - heading) within it, and a
    bearing nearer the heading is taken at once."""
    from swarm.sim.deployed import VEHICLES, Bearing

    b = Bearing(np.array([0.5]), np.array([0.0]), 5.0, np.array([1.0]))
    assert b.turn_rate(np.zeros(1), 0.1)[0] == pytest.approx(0.5)  # 0.1 rad slewed x 5
    assert b.turn_rate(np.zeros(1), 10.0)[0] == pytest.approx(1.0)  # at the bearing: capped
    b = Bearing(np.array([0.1]), np.array([0.4]), 5.0, np.array([1.0]))
    assert b.turn_rate(np.zeros(1), 0.1)[0] == pytest.approx(0.5)  # nearer: at once
    # a full-scale turn from straight: w_max (1 - exp(-gain t)), here through the mock's lag
    b = Bearing(np.array([0.0]), np.array([0.0]), 5.0, np.array([1.0]))
    b.target = np.array([1.0 / 5.0])  # what the link sends for w = 1 rad/s
    _, _, _, wa = _respond(np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros(1),
                           np.zeros(1), np.array([1.0]), TAU[:40], 0.0, None, None, b)
    assert wa[0] == pytest.approx(1.0 - np.exp(-5.0 * 0.2), abs=0.02)  # at 0.2 s
    assert VEHICLES["px4-rover"].bearing_gain == 5.0  # the SIH airframe's RO_YAW_P


def test_a_held_command_is_driven_until_the_loop_takes_the_new_one():
    """Response.loop_delay_s: the command of the period before until ``until_s``, then the new
    one, the substep it falls in driven in two pieces; exact arcs either side."""
    from swarm.sim.deployed import Held

    tau = np.arange(1, 6) * 0.01  # a 50 ms period in 10 ms substeps
    held = Held(np.array([1.0]), np.array([0.0]), 0.025)
    ps, _, va, _ = _respond(np.zeros((1, 2)), np.zeros(1), np.array([1.0]), np.zeros(1),
                            np.array([2.0]), np.zeros(1), tau, 0.0, held=held)
    # 25 ms at 1 m/s, then 25 ms at 2 m/s: 0.075 m; at 20 ms still the old command
    assert ps[-1, 0, 0] == pytest.approx(0.075, abs=1e-12)
    assert ps[1, 0, 0] == pytest.approx(0.02, abs=1e-12)
    assert ps[2, 0, 0] == pytest.approx(0.025 + 0.005 * 2.0, abs=1e-12)
    assert va[0] == 2.0
    # turning: the held turn rate first, then the new one (the heading's integral)
    held = Held(np.array([1.0]), np.array([1.0]), 0.02)
    _, ths, _, _ = _respond(np.zeros((1, 2)), np.zeros(1), np.ones(1), np.ones(1),
                            np.ones(1), np.array([-1.0]), tau, 0.0, held=held)
    assert ths[-1, 0] == pytest.approx(0.02 - 0.03, abs=1e-12)
    # nothing held (until 0): the new command throughout, as without one
    ref, _ = arc(np.zeros((1, 2)), np.zeros(1), np.array([2.0]), np.array([0.5]), tau)
    ps, _, _, _ = _respond(np.zeros((1, 2)), np.zeros(1), np.zeros(1), np.zeros(1),
                           np.array([2.0]), np.array([0.5]), tau, 0.0,
                           held=Held(np.ones(1), np.zeros(1), 0.0))
    np.testing.assert_allclose(ps, ref, atol=1e-12)
