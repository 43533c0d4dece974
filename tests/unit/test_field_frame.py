"""GNSS realism and the geofence in the math: margins, the own-fix gate, the fence holds and
rule 8, measurement noise from the reported accuracy, and the CLI's no-go wording."""

from __future__ import annotations

import math

import msgspec
import numpy as np
import pytest

from swarm.cli import main
from swarm.config import load_scenario, with_gnss_preset
from swarm.errors import MessageError
from swarm.mesh import messages as msg
from swarm.onboard import ownfix
from swarm.onboard.core import OnboardCore
from swarm.onboard.inputs import Action, Inputs, Observation, OwnState
from swarm.scenario import build
from tests.conftest import ROOT

FIELD = ROOT / "configs" / "paper-field.toml"
FENCED = ROOT / "tests" / "configs" / "fence_exit.toml"


# ---------------------------------------------------------------- margins and swarm check


def test_the_controller_works_to_the_limits_less_three_sigma_of_both_ends():
    m = build(load_scenario(FIELD))  # rtk: 0.02 m per vehicle and target
    np.testing.assert_allclose(m.margin, 0.12)
    np.testing.assert_allclose(m.d_lo, m.d_min + 0.12)
    np.testing.assert_allclose(m.d_hi, m.d_max - 0.12)
    # the paper's own example assumes exact positions: no margin, the law unchanged
    assert not np.any(build(load_scenario(ROOT / "configs" / "paper.toml")).margin)


def test_check_with_plain_gnss_is_a_no_go_naming_the_accuracy(capsys):
    assert main(["check", str(FIELD), "--mode", "deployed"]) == 0
    assert "GNSS margin, up to 0.12 m" in capsys.readouterr().out
    assert main(["check", str(FIELD), "--mode", "deployed", "--gnss", "gnss"]) == 1
    out = capsys.readouterr().out
    assert "GNSS accuracy 1.5 m per vehicle and 1.5 m for the target (preset gnss)" in out
    assert "keeps 9 m (3 sigma of both ends) from each limit" in out
    # limits widened for it: go
    assert main(["check", str(ROOT / "configs" / "paper-field-gnss.toml"), "--mode",
                 "deployed"]) == 0


def test_a_preset_override_uses_what_it_reports():
    sc = with_gnss_preset(load_scenario(FIELD), "gnss")
    assert (sc.gnss.preset, sc.gnss.accuracy_m, sc.gnss.target_accuracy_m) == ("gnss", 1.5, 1.5)
    assert with_gnss_preset(sc, "exact").gnss.accuracy_m == 0.0


def test_a_fence_in_latlon_and_in_metres_is_the_same_fence(tmp_path):
    sc = load_scenario(FENCED)
    text = FENCED.read_text().split("[fence]")[0]
    metres = ", ".join(f"[{e:.4f}, {n:.4f}]" for e, n in sc.fence.polygon_m)
    p = tmp_path / "m.toml"
    p.write_text(text + f"[fence]\npolygon_m = [{metres}]\n")
    other = load_scenario(p)
    np.testing.assert_allclose(other.fence.polygon_deg, sc.fence.polygon_deg, atol=1e-7)
    # the 50 m x 55 m rectangle of the file
    np.testing.assert_allclose(sc.fence.polygon_m, [(-20, -25), (30, -25), (30, 30), (-20, 30)],
                               atol=0.02)


# ---------------------------------------------------------------- the own-fix gate


def _gate(acc=0.02):
    return ownfix.OwnFix(np.array([acc]))


def _step(g, t, x, vx=0.0, fix=6, acc=0.02):
    return int(g.step(np.array([t]), np.array([x]), np.array([0.0]), np.array([vx]),
                      np.array([0.0]), np.array([fix]), np.array([acc]))[0])


def test_the_gate_follows_motion_rejects_a_jump_then_holds_and_recovers():
    g = _gate()
    for k in range(40):  # 2 m/s along x at 20 Hz: accepted
        assert _step(g, k * 0.05, k * 0.1, vx=2.0) == ownfix.OK
    x_last = 39 * 0.1
    assert not g.dead_reckoning()[0]
    # a 5 m jump: rejected, the estimate goes on by dead reckoning
    t = 40 * 0.05
    assert _step(g, t, x_last + 0.1 + 5.0, vx=2.0) == ownfix.OK
    assert g.dead_reckoning()[0] and g.jump_m[0] == pytest.approx(5.0, abs=1e-9)
    assert g.xy[0, 0] == pytest.approx(x_last + 0.1)
    # still jumped 2 s later: hold (GLITCH); the vehicle stops, the estimate stays
    cause = ownfix.OK
    for k in range(1, 50):
        cause = _step(g, t + k * 0.05, x_last + 0.1 + 5.0, vx=0.0)
    assert cause == ownfix.GLITCH and g.rejected[0] == 50
    # the glitch ends: the report agrees with the estimate again, no hold
    assert _step(g, t + 2.6, x_last + 0.1, vx=0.0) == ownfix.OK
    assert not g.dead_reckoning()[0]


def test_no_3d_fix_or_a_degraded_accuracy_holds_with_hysteresis():
    g = _gate()
    assert _step(g, 0.0, 0.0) == ownfix.OK
    assert _step(g, 0.05, 0.0, fix=2) == ownfix.NO_FIX
    assert g.limit_m()[0] == pytest.approx(0.05)  # max(2 x 0.02, the 5 cm floor)
    assert _step(g, 0.1, 0.0, acc=0.06) == ownfix.DEGRADED
    assert _step(g, 0.15, 0.0, acc=0.045) == ownfix.DEGRADED  # not clearly back yet
    assert _step(g, 0.2, 0.0, acc=0.03) == ownfix.OK
    assert _step(g, 0.25, 0.0, fix=-1, acc=math.nan) == ownfix.OK  # not reported: no gate


def test_after_a_long_silence_the_next_report_is_taken_as_it_is():
    g = _gate()
    _step(g, 0.0, 0.0)
    assert _step(g, 5.0, 30.0) == ownfix.OK and g.xy[0, 0] == 30.0


# ---------------------------------------------------------------- in the onboard core


def _own(x, y, heading=0.0, t=0.0, **kw):
    return OwnState(t, x, y, heading, 0.0, 0.0, True, True, True, **kw)


def _everyone(m, t, target=None):
    p0 = m.target.position(0.0) if target is None else target
    return (Observation(0, t, *p0, pos_std_m=0.02),) + tuple(
        Observation(j, t, *m.p_init[j - 1], 0.0, 0.0, pos_std_m=0.02) for j in (1, 3))


def test_a_glitch_is_not_published_and_the_reason_says_so():
    m = build(load_scenario(FIELD))
    c = OnboardCore(m, 2)
    x, y = m.p_init[1]
    c.step(Inputs(0.0, _own(x, y, t=0.0, fix_type=6, pos_std_m=0.02), _everyone(m, 0.0),
                  action=Action.START))
    r = c.step(Inputs(0.05, _own(x + 5.0, y, t=0.05, fix_type=6, pos_std_m=0.02),
                      _everyone(m, 0.05)))
    assert (r.setpoint.x_m, r.setpoint.y_m) == (x, y)  # what the agent publishes
    assert "own GNSS report 5.0 m off the estimate: rejected, dead reckoning" in \
        r.telemetry.reason
    assert any(e.startswith("own fix ok -> rejecting") for e in r.events)
    assert r.telemetry.own_fix == "rejecting"


def test_a_degraded_own_fix_holds_and_says_why():
    m = build(load_scenario(FIELD))
    c = OnboardCore(m, 2)
    x, y = m.p_init[1]
    c.step(Inputs(0.0, _own(x, y, fix_type=6, pos_std_m=0.02), _everyone(m, 0.0),
                  action=Action.START))
    r = c.step(Inputs(0.05, _own(x, y, t=0.05, fix_type=3, pos_std_m=1.5), _everyone(m, 0.05)))
    assert (r.setpoint.v_m_s, r.setpoint.w_rad_s) == (0.0, 0.0) and r.setpoint.stream
    assert "own GNSS accuracy 1.50 m beyond the 0.05 m the limits allow" in r.telemetry.reason


def test_the_target_outside_the_fence_holds_every_agent():
    m = build(load_scenario(FENCED))
    c = OnboardCore(m, 2)
    x, y = m.p_init[1]
    r = c.step(Inputs(0.0, _own(x, y), _everyone(m, 0.0), action=Action.START))
    assert r.setpoint.v_m_s > 0.0
    outside = np.array([31.0, 1.9])  # the fence's east side is at x = 30 m
    for k in range(1, 6):  # the target track restarts there (a jump beyond the gate)
        r = c.step(Inputs(0.05 * k, _own(x, y, t=0.05 * k), _everyone(m, 0.05 * k, outside)))
    assert (r.setpoint.v_m_s, r.setpoint.w_rad_s) == (0.0, 0.0)
    assert "target closer than 9.21 m to the geofence (the enclosure no longer fits): " \
        "holding inside it" in r.telemetry.reason
    assert r.telemetry.hold == "fence_target"


def test_rule_8_stops_a_vehicle_heading_out_before_the_fence():
    """An agent 2 m inside the fence driving straight at it at full speed: every speed that
    would leave it, after one period and a full stop, less than the margin inside is refused."""
    m = build(load_scenario(FENCED))
    c = OnboardCore(m, 5)
    ctl = c.batch.controller
    assert ctl.fences, "the fenced scenario gives the controller its polygon"
    P = np.zeros((c.batch.batch.n_vertices, 2))
    theta = np.array([0.0])  # east, at the fence x = 30 m
    cand = np.array([[0.0, 0.5, 1.0, 2.0, 3.0]])
    P[c.batch.batch.self_idx[0]] = (28.0, 0.0)
    ok, line = ctl._fence_ok(P, theta, np.array([0.0]), cand, np.array([0.05]), np.array([0.0]))
    ok, line = ok[0], line[0]
    # travel = v dt + stop(v): 0.5 -> 0.12 m, 2 -> 0.97 m (1.03 m left), 3 -> 1.95 m: 5 cm
    # short of the fence, less than the 1 m an agent keeps (swarm.gnss.fence_margin)
    assert list(ok) == [True, True, True, True, False]
    assert line.all()  # even 3 m/s stops 5 cm short of the line itself
    # heading away from the fence every speed is fine
    ok_back = ctl._fence_ok(P, np.array([math.pi]), np.array([0.0]), cand,
                            np.array([-0.05]), np.array([0.0]))[0][0]
    assert ok_back.all()


def test_reported_accuracy_sets_the_measurement_noise():
    m = build(load_scenario(FIELD))
    c = OnboardCore(m, 2)
    k1 = c._track_of[1]
    assert c.batch.tracks.r_pos[k1] == pytest.approx(0.05)  # the floor above rtk's 0.02
    obs = (Observation(1, 0.0, *m.p_init[0], 0.0, 0.0, pos_std_m=1.5),)
    c.step(Inputs(0.0, _own(*m.p_init[1]), obs))
    assert c.batch.tracks.r_pos[k1] == pytest.approx(1.5)


def test_accuracies_on_the_mesh_are_validated():
    good = msg.AgentState(1, 2, 1, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, "running", 0.0, 0.02)
    assert msg.decode(msg.encode(good)).pos_std_m == 0.02
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(MessageError):
            msg.decode(msg.encode(msgspec.structs.replace(good, pos_std_m=bad)))
    with pytest.raises(MessageError):
        msg.decode(msg.encode(msg.TargetObs(1, 1, 0.0, 1.0, 2.0, -0.5)))


@pytest.mark.parametrize("fault, moves", [("glitch", True), ("degraded", False)])
def test_an_agent_held_for_a_glitch_gives_way_to_the_target_but_not_without_a_fix(fault, moves):
    """Controller rule 9 for an own-fix hold: dead-reckoning through a glitch the agent still
    knows where it is and gets off the line of a target coming at it; with a degraded fix it
    has nothing to move by and stands still (found in SITL: held still for a glitch, vehicle 2
    was run into by the target, 0.798 m against 0.8)."""
    m = build(load_scenario(FIELD))
    c = OnboardCore(m, 2)
    x, y = m.p_init[1]
    c.step(Inputs(0.0, _own(x, y, fix_type=6, pos_std_m=0.02), _everyone(m, 0.0),
                  action=Action.START))
    r = None
    for k in range(1, 61):  # 3 s: a glitch holds after 2 s of rejected reports
        t = 0.05 * k
        p0 = np.array([x - 6.0 + 1.0 * t, y])  # the target drives east at 1 m/s, at agent 2
        seen = (Observation(0, t, *p0, pos_std_m=0.02),) + _everyone(m, t)[1:]
        own = (_own(x + 5.0, y, t=t, fix_type=6, pos_std_m=0.02) if fault == "glitch"
               else _own(x, y, t=t, fix_type=3, pos_std_m=1.5))
        r = c.step(Inputs(t, own, seen))
    assert r.telemetry.hold == "own_fix" and r.setpoint.stream
    assert r.telemetry.own_fix == fault
    commanded = (r.setpoint.v_m_s, r.setpoint.w_rad_s) != (0.0, 0.0)
    assert commanded == moves, (r.setpoint, r.telemetry.reason)


def test_after_our_own_freeze_the_backlog_is_taken_as_it_is():
    """The agent's process stood still 3 s while its vehicle drove on and stopped: the link
    delivers its backlog (a report 1.5 s old, then the newest, 3 m on, at rest); the gate takes
    both as they are instead of holding on to a prediction from the stale one."""
    g = _gate()

    def step(now, t, x, vx):
        return int(g.step(np.array([t]), np.array([x]), np.array([0.0]), np.array([vx]),
                          np.array([0.0]), np.array([6]), np.array([0.02]),
                          np.array([now]))[0])

    for k in range(40):  # 2 m/s at 20 Hz
        assert step(k * 0.05, k * 0.05, k * 0.1, 2.0) == ownfix.OK
    t0, x0 = 39 * 0.05, 39 * 0.1
    assert step(t0 + 3.0, t0 + 1.5, x0 + 3.0, 2.0) == ownfix.OK  # the backlog's first
    assert step(t0 + 3.05, t0 + 3.0, x0 + 5.5, 0.0) == ownfix.OK  # the newest, at rest
    assert not g.dead_reckoning()[0] and g.xy[0, 0] == pytest.approx(x0 + 5.5)
    # a second later the gate is back: a jump is rejected again
    for k in range(1, 22):
        step(t0 + 3.05 + 0.05 * k, t0 + 3.0 + 0.05 * k, x0 + 5.5, 0.0)
    assert step(t0 + 4.2, t0 + 4.15, x0 + 10.5, 0.0) == ownfix.OK
    assert g.dead_reckoning()[0]
