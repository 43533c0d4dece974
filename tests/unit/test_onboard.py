"""The onboard core: phase machine, loss/staleness policy, and one agent == the batch."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from swarm.config import VehicleConfig, load_scenario
from swarm.onboard import core as onboard_core
from swarm.onboard import phase as ph
from swarm.onboard import policy
from swarm.onboard.core import BatchCore, BatchInputs, OnboardCore
from swarm.onboard.inputs import (
    Action,
    Inputs,
    Liveliness,
    Observation,
    OwnState,
    Phase,
    Request,
    TrackState,
)
from swarm.scenario import build
from tests.conftest import ROOT

P, A, R = Phase, Action, Request


@pytest.mark.parametrize("phase", list(Phase))
@pytest.mark.parametrize("action, nxt, req", [(A.START, P.STARTING, R.ENGAGE),
                                              (A.HOLD, P.HOLDING, R.HOLD),
                                              (A.STOP, P.STOPPED, R.STOP),
                                              (A.LAND, P.STOPPED, R.STOP),
                                              (A.RTL, P.RETURNING, R.RTL)])
def test_every_command_from_every_phase_rover(phase, action, nxt, req):
    n, r, reset = ph.on_action(np.array([phase]), np.array([action]), np.array([False]),
                               np.array([False]))
    assert (n[0], r[0], reset[0]) == (nxt, req, action == A.START)


@pytest.mark.parametrize("phase", list(Phase))
@pytest.mark.parametrize("airborne, action, nxt, req", [
    (False, A.START, P.TAKING_OFF, R.TAKEOFF), (True, A.START, P.STARTING, R.ENGAGE),
    (True, A.HOLD, P.HOLDING, R.HOLD), (False, A.HOLD, P.HOLDING, R.HOLD),
    # no command ever disarms a copter in the air: stop holds it
    (True, A.STOP, P.HOLDING, R.HOLD), (False, A.STOP, P.STOPPED, R.STOP),
    (True, A.LAND, P.LANDING, R.LAND), (False, A.LAND, P.STOPPED, R.STOP),
    (True, A.RTL, P.RETURNING, R.RTL)])
def test_every_command_from_every_phase_copter(phase, airborne, action, nxt, req):
    n, r, _ = ph.on_action(np.array([phase]), np.array([action]), np.array([True]),
                           np.array([airborne]))
    assert (n[0], r[0]) == (nxt, req)


def test_no_request_ever_disarms_a_flying_copter():
    phases = np.repeat(np.array(list(Phase)), len(Action))
    actions = np.tile(np.array(list(Action)), len(Phase))
    _, r, _ = ph.on_action(phases, actions, np.ones(phases.size, bool), np.ones(phases.size, bool))
    assert not np.any(r == R.STOP)
    _, r2 = ph.on_vehicle(phases, np.ones(phases.size, bool), np.ones(phases.size, bool),
                          np.zeros(phases.size, bool), np.zeros(phases.size, bool))
    assert not np.any(r2 == R.STOP)


def _vehicle(phase, armed, guided, failed=False, landed=True, pilot=False, at_layer=False,
             just=False):
    n, r = ph.on_vehicle(np.array([phase]), np.array([armed]), np.array([guided]),
                         np.array([failed]), np.array([landed]), np.array([pilot]),
                         np.array([at_layer]), np.array([just]))
    return Phase(int(n[0])), Request(int(r[0]))


@settings(max_examples=50, deadline=None)
@given(hs.integers(1, 6), hs.data())
def test_agents_running_under_control_keep_running_as_the_whole_cycle_says(K, data):
    """on_vehicle's shortcut (every agent RUNNING, armed and guided) gives what the whole
    cycle gives them: the same inputs with one more agent, not running, take the long way."""
    flags = [np.array(data.draw(hs.lists(hs.booleans(), min_size=K + 1, max_size=K + 1)))
             for _ in range(6)]  # failed, landed, pilot, at_layer, just, retry
    phases = np.array([P.RUNNING] * K + [data.draw(hs.sampled_from(list(Phase)))])
    ones = np.ones(K + 1, bool)
    if phases[-1] == P.RUNNING:
        ones[-1] = False  # not under control: the long way
    short = ph.on_vehicle(phases[:K], ones[:K], ones[:K], *(f[:K] for f in flags[:5]),
                          retry=flags[5][:K])
    whole = ph.on_vehicle(phases, ones, ones, *flags[:5], retry=flags[5])
    for a, b in zip(short, whole):
        np.testing.assert_array_equal(a, b[:K])
        assert a.dtype == b.dtype == np.int8


def test_no_command_keeps_the_phase_and_the_vehicle_moves_starting_on():
    phases = np.array(list(Phase))
    n, r, _ = ph.on_action(phases, np.zeros(len(Phase), dtype=int), np.zeros(len(Phase), bool),
                           np.zeros(len(Phase), bool))
    np.testing.assert_array_equal(n, phases)
    assert np.all(r == R.NONE)
    s = np.full(4, P.STARTING)
    out, _ = ph.on_vehicle(s, np.array([1, 1, 0, 1], bool), np.array([1, 0, 1, 0], bool),
                           np.array([0, 0, 0, 1], bool))
    assert list(out) == [P.RUNNING, P.STARTING, P.STARTING, P.IDLE]
    # a refused engage that may be retried is asked again, one that may not ends the start
    out, req = ph.on_vehicle(np.full(2, P.STARTING), np.zeros(2, bool), np.zeros(2, bool),
                             np.ones(2, bool), retry=np.array([1, 0], bool))
    assert list(out) == [P.STARTING, P.IDLE] and list(req) == [R.ENGAGE, R.NONE]
    assert _vehicle(P.HOLDING, True, True, True)[0] == P.HOLDING
    # the autopilot leaving the guided mode (or disarming) while RUNNING hands it over
    r = np.full(3, P.RUNNING)
    out, _ = ph.on_vehicle(r, np.array([1, 1, 0], bool), np.array([1, 0, 1], bool),
                           np.zeros(3, bool))
    assert list(out) == [P.RUNNING, P.PREEMPTED, P.PREEMPTED]
    # and PREEMPTED never goes back by itself
    assert _vehicle(P.PREEMPTED, True, True)[0] == P.PREEMPTED


def test_copter_cycle_transitions():
    # climbing: nothing until the layer, then enter the guided mode
    assert _vehicle(P.TAKING_OFF, True, False, landed=False) == (P.TAKING_OFF, R.NONE)
    assert _vehicle(P.TAKING_OFF, True, False, landed=False, at_layer=True) == \
        (P.STARTING, R.ENGAGE)
    # the takeoff request failed / the autopilot disarmed itself / the pilot took it
    assert _vehicle(P.TAKING_OFF, False, False, failed=True)[0] == P.IDLE
    assert _vehicle(P.TAKING_OFF, False, False)[0] == P.PREEMPTED
    assert _vehicle(P.TAKING_OFF, True, False, landed=False, pilot=True)[0] == P.PREEMPTED
    # the step that set TAKING_OFF has not armed yet: no verdict
    assert _vehicle(P.TAKING_OFF, False, False, just=True)[0] == P.TAKING_OFF
    # landing and returning end on the ground, disarmed
    for p in (P.LANDING, P.RETURNING):
        assert _vehicle(p, True, False, landed=False)[0] == p
        assert _vehicle(p, True, False, landed=True)[0] == p  # landed, not yet disarmed
        assert _vehicle(p, False, False, landed=True)[0] == P.STOPPED
        assert _vehicle(p, True, False, landed=False, pilot=True)[0] == P.PREEMPTED
    assert _vehicle(P.HOLDING, True, False, landed=False, pilot=True)[0] == P.PREEMPTED


def test_policy_known_values():
    st = policy.track_states(np.array([1, 1, 1, 0, 1], bool), np.array([0, 0, 1, 0, 0], bool),
                             np.array([0.1, 2.0, 0.1, np.inf, 0.5]), np.full(5, 1.0))
    assert list(st) == [TrackState.FRESH, TrackState.STALE, TrackState.LEFT,
                        TrackState.NEVER_SEEN, TrackState.FRESH]
    # agent 0 owns tracks 0-2 (2 = its target), agent 1 owns 3-4 (4 = its target)
    is_t = np.array([0, 0, 1, 0, 1], bool)
    owner = np.array([0, 0, 0, 1, 1])
    assert list(policy.hold_causes(st, is_t, owner, 2)) == [policy.HOLD_TARGET_LOST,
                                                            policy.HOLD_NEVER_SEEN]
    age = np.array([0.1, 2.0, 0.1, np.inf, 0.5])
    assert list(policy.coasting(st, is_t, age)) == [False, True, False, False, False]
    # a neighbour without a state for COAST_AFTER_S is coasted before it is stale
    age[0] = policy.COAST_AFTER_S + 0.01
    assert list(policy.coasting(st, is_t, age)) == [True, True, False, False, False]


def _coast(xy, v, age, coast, a=2.0, heading=np.nan, v_cmd=np.nan, w_cmd=np.nan, turn=np.nan):
    n = len(xy)
    f = lambda x: np.broadcast_to(np.asarray(x, dtype=float), (n,))  # noqa: E731
    return policy.coasted(np.asarray(xy, float), np.asarray(v, float), f(heading), f(v_cmd),
                          f(w_cmd), f(turn), f(coast), f(a), f(age))


def test_coasted_known_values():
    """Its setpoint for the coast time, then braking to a stop along its heading."""
    # nothing said: on at its own speed along its velocity, then braking
    p, w = _coast([[1.0, 2.0], [0.0, 0.0], [5.0, 5.0]], [[3.0, 4.0], [2.0, 0.0], [0.0, 0.0]],
                  [0.5, 10.0, 7.0], [1.0, 1.0, 3.0])
    np.testing.assert_allclose(p[0], [1.0 + 1.5, 2.0 + 2.0])  # 2.5 m along (0.6, 0.8)
    np.testing.assert_allclose(w[0], [3.0, 4.0])
    np.testing.assert_allclose(p[1], [2.0 + 1.0, 0.0])  # 1 s at 2 m/s + 2^2 / (2 * 2)
    np.testing.assert_allclose(w[1], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(p[2], [5.0, 5.0])
    # half-way through braking: 5 m/s for 1 s, then 1 s at 2 m/s^2 (5 - 1 = 4 m), at 3 m/s
    p, w = _coast([[1.0, 2.0]], [[3.0, 4.0]], [2.0], [1.0])
    np.testing.assert_allclose(p[0], np.array([1.0, 2.0]) + np.array([0.6, 0.8]) * 9.0)
    np.testing.assert_allclose(w[0], [1.8, 2.4])
    # its setpoint slower than it moves (it was braking when its agent froze): 2 m/s to 1 m/s
    # at 2 m/s^2 takes 0.5 s (0.75 m), then 1 m/s for 1.5 s, then 0.25 m to a stop
    p, _ = _coast([[0.0, 0.0]], [[2.0, 0.0]], [5.0], [2.0], v_cmd=1.0)
    np.testing.assert_allclose(p[0], [0.75 + 1.5 + 0.25, 0.0], atol=1e-12)
    # no coast time (NaN): braking at once; a garbled age is none
    p, _ = _coast([[0.0, 0.0]], [[2.0, 0.0]], [np.nan], [np.nan])
    np.testing.assert_allclose(p[0], [0.0, 0.0])


def test_coasted_turning_follows_the_arc_it_was_sent():
    """An ArduPilot rover holds its turn rate: a circle of radius v / w; a PX4 rover turns only
    for the turning time, then drives straight."""
    v, w = 1.0, np.pi / 2  # radius 2 / pi, a full circle in 4 s
    p, vel = _coast([[0.0, 0.0]], [[1.0, 0.0]], [4.0], [4.0], a=1e6, heading=0.0,
                    v_cmd=v, w_cmd=w, turn=4.0)
    np.testing.assert_allclose(p[0], [0.0, 0.0], atol=2e-3)  # back where it started
    np.testing.assert_allclose(vel[0], [1.0, 0.0], atol=1e-9)
    p, _ = _coast([[0.0, 0.0]], [[1.0, 0.0]], [1.0], [4.0], a=1e6, heading=0.0,
                  v_cmd=v, w_cmd=w, turn=4.0)
    r = v / w
    np.testing.assert_allclose(p[0], [r, r], atol=2e-3)  # a quarter circle
    p, vel = _coast([[0.0, 0.0]], [[1.0, 0.0]], [3.0], [4.0], a=1e6, heading=0.0,
                    v_cmd=v, w_cmd=w, turn=1.0)
    np.testing.assert_allclose(p[0], [r, r + 2.0], atol=2e-3)  # a quarter, then 2 m north
    np.testing.assert_allclose(vel[0], [0.0, 1.0], atol=1e-9)


@given(hs.floats(0.0, 5.0), hs.floats(0.0, 3.0), hs.floats(-1.5, 1.5), hs.floats(0.0, 5.0),
       hs.floats(0.0, 10.0), hs.floats(0.5, 5.0))
def test_coasted_never_goes_further_than_its_speed_allows(speed, v_cmd, w, coast, age, a):
    """Distance covered <= max speed * time, and it ends at rest after the coast and a stop."""
    p, vel = _coast([[0.0, 0.0]], [[speed, 0.0]], [age], [coast], a=a, heading=0.0,
                    v_cmd=v_cmd, w_cmd=w, turn=coast)
    assert np.hypot(*p[0]) <= max(speed, v_cmd) * age + 1e-9
    if age > coast + max(speed, v_cmd) / a + 1e-9:
        assert np.hypot(*vel[0]) < 1e-9


# ---------------------------------------------------------------- one agent == the batch

FIELD = ROOT / "configs" / "paper-field.toml"


def _models():
    a = build(load_scenario(FIELD))
    sc = load_scenario(ROOT / "configs" / "paper.toml")
    b = build(dataclasses.replace(sc, vehicle=VehicleConfig(2.5, math.radians(70), 20.0)))
    return [a, b]


def _observations(models, p, v, theta, t, rng):
    """Each agent's messages this period: neighbours' states and the target, some dropped,
    some stamped earlier (late), in a random arrival order. Keyed by (scenario, agent)."""
    out = {}
    for s, m in enumerate(models):
        p0 = m.target.position(t)
        for i in range(m.n):
            msgs = []
            for j in [j for j in m.local_view(i).neighbours] + [None]:
                if rng.random() < 0.15:
                    continue
                stamp = t - (0.05 * rng.integers(1, 3) if rng.random() < 0.1 else 0.0)
                if j is None:
                    msgs.append(Observation(0, stamp, *(p0 + rng.normal(0, 0.02, 2))))
                else:
                    vel = v[s][j] * np.array([math.cos(theta[s][j]), math.sin(theta[s][j])])
                    msgs.append(Observation(j + 1, stamp, *p[s][j], *vel))
            rng.shuffle(msgs)
            out[s, i] = msgs
    return out


def test_agents_cores_and_the_batched_core_give_identical_setpoints():
    models = _models()
    rng = np.random.default_rng(5)
    singles = {(s, i): OnboardCore(m, i + 1) for s, m in enumerate(models) for i in range(m.n)}
    batch = BatchCore([(m, list(range(m.n))) for m in models])
    rows = [(s, i) for s, m in enumerate(models) for i in range(m.n)]
    track_of = {(*rows[o], int(src)): k  # (scenario, agent, source) -> batch track
                for k, (src, o) in enumerate(zip(batch.track_source, batch.track_owner))}
    p = [m.p_init.copy() for m in models]
    theta = [m.theta_init.copy() for m in models]
    v = [np.zeros(m.n) for m in models]
    dt = 0.05
    compared = 0
    for step in range(120):
        t = step * dt
        obs = _observations(models, p, v, theta, t, rng)
        left = {(0, 2, 3)} if step == 60 else set()  # agent 3 of scenario 0 leaves the mesh
        action = A.START if step == 1 else A.NONE
        flat = [(s, i, o) for (s, i), msgs in obs.items() for o in msgs]
        bi = BatchInputs(
            now=t, x=np.concatenate([q[:, 0] for q in p]), y=np.concatenate([q[:, 1] for q in p]),
            heading=np.concatenate(theta), armed=np.ones(sum(m.n for m in models), bool),
            guided=np.ones(sum(m.n for m in models), bool),
            link_ok=np.ones(sum(m.n for m in models), bool),
            obs_track=np.array([track_of[s, i, o.source] for s, i, o in flat]),
            obs_t=np.array([o.t_s for _, _, o in flat]),
            obs_z=np.array([[[o.x_m, o.vx_m_s], [o.y_m, o.vy_m_s]] for _, _, o in flat]),
            obs_has_vel=np.array([o.source != 0 for _, _, o in flat]),
            left=np.array([track_of[s, i, src] for (s, src, _) in left for i in range(models[s].n)
                           if (s, i, src) in track_of], dtype=np.intp),
            action=np.full(sum(m.n for m in models), action))
        out = batch.step(bi)
        row = 0
        for s, m in enumerate(models):
            for i in range(m.n):
                lv = tuple(Liveliness(src, False) for (ss, src, _) in left if ss == s
                           and (s, i, src) in track_of)
                own = OwnState(t, *p[s][i], theta[s][i], 0.0, 0.0, True, True, True)
                sp = singles[s, i].step(Inputs(t, own, tuple(obs[s, i]), lv, action)).setpoint
                assert (sp.v_m_s, sp.w_rad_s, sp.stream, sp.request) == \
                    (out.v[row], out.w[row], out.stream[row], out.request[row]), (step, s, i)
                compared += out.v[row] != 0.0
                row += 1
        vv = np.where(out.stream, out.v, 0.0)
        ww = np.where(out.stream, out.w, 0.0)
        row = 0
        for s, m in enumerate(models):
            for i in range(m.n):
                th = theta[s][i]
                p[s][i] += vv[row] * dt * np.array([math.cos(th), math.sin(th)])
                theta[s][i] += ww[row] * dt
                v[s][i] = vv[row]
                row += 1
    assert compared > 500  # the agents really moved: the comparison is not of zeros


# ---------------------------------------------------------------- behaviours of one agent


def _own(x, y, heading=0.0, link_ok=True):
    return OwnState(0.0, x, y, heading, 0.0, 0.0, True, True, link_ok)


@pytest.fixture
def core():
    m = build(load_scenario(FIELD))
    c = OnboardCore(m, 2)  # neighbours 1 and 3
    assert c.neighbours == [1, 3]
    return c, m


def _everyone(m, t, skip=()):
    p0 = m.target.position(0.0)
    out = [Observation(0, t, *p0)] if 0 not in skip else []
    out += [Observation(j, t, *m.p_init[j - 1], 0.0, 0.0) for j in (1, 3) if j not in skip]
    return tuple(out)


def test_a_start_runs_the_controller_once_the_vehicle_is_guided(core):
    c, m = core
    r = c.step(Inputs(0.0, _own(*m.p_init[1], m.theta_init[1]), _everyone(m, 0.0)))
    assert r.telemetry.phase == "idle" and not r.setpoint.stream
    r = c.step(Inputs(0.05, _own(*m.p_init[1], m.theta_init[1]), _everyone(m, 0.05),
                      action=Action.START))
    assert r.setpoint.request == Request.ENGAGE and r.telemetry.phase == "running"
    assert r.setpoint.stream and r.setpoint.v_m_s > 0.0
    assert "phase idle -> running" in r.events


def test_an_agent_engaged_early_waits_for_the_common_start_time(core):
    """Rule 14: guided at once (ArduPilot), it streams zero setpoints until the start command's
    start time, then drives; a start time in the past or too far ahead is not waited for."""
    c, m = core
    own = _own(*m.p_init[1], m.theta_init[1])
    r = c.step(Inputs(0.0, own, _everyone(m, 0.0), action=Action.START, start_epoch_s=1.5))
    assert r.telemetry.phase == "running" and r.setpoint.stream
    assert (r.setpoint.v_m_s, r.setpoint.w_rad_s) == (0.0, 0.0)
    assert r.telemetry.hold == "start_time" and "at the start time, in 1.5 s" in r.telemetry.reason
    r = c.step(Inputs(1.45, dataclasses.replace(own, t_s=1.45), _everyone(m, 1.45)))
    assert (r.setpoint.v_m_s, r.setpoint.w_rad_s) == (0.0, 0.0)
    r = c.step(Inputs(1.5, dataclasses.replace(own, t_s=1.5), _everyone(m, 1.5)))
    assert r.telemetry.hold == "none" and r.setpoint.v_m_s > 0.0
    for epoch in (-3.0, 2.0 + onboard_core.MAX_START_WAIT_S + 1.0):  # past; a clock far off
        r = c.step(Inputs(2.0, dataclasses.replace(own, t_s=2.0), _everyone(m, 2.0),
                          action=Action.START, start_epoch_s=epoch))
        assert r.telemetry.hold == "none" and r.setpoint.v_m_s > 0.0


def test_target_never_seen_or_stale_holds_with_a_zero_setpoint(core):
    c, m = core
    own = _own(*m.p_init[1], m.theta_init[1])
    r = c.step(Inputs(0.0, own, _everyone(m, 0.0, skip=(0,)), action=Action.START))
    assert r.setpoint.stream and (r.setpoint.v_m_s, r.setpoint.w_rad_s) == (0.0, 0.0)
    assert r.telemetry.reason == "holding: no estimate of target yet"
    c.step(Inputs(0.1, own, _everyone(m, 0.1)))
    r = c.step(Inputs(2.0, dataclasses.replace(own, t_s=2.0),
                      _everyone(m, 2.0, skip=(0,))))  # target 1.9 s old
    assert (r.setpoint.v_m_s, r.setpoint.w_rad_s) == (0.0, 0.0)
    assert "target estimate stale" in r.telemetry.reason and r.telemetry.status == "fallback"


def test_a_neighbour_that_leaves_is_coasted_to_a_stop_and_the_agent_keeps_enclosing(core):
    c, m = core
    own = _own(*m.p_init[1], m.theta_init[1])
    c.step(Inputs(0.0, own, _everyone(m, 0.0), action=Action.START))
    # its vehicle drives its last setpoint 0.2 s more (its autopilot's timeout), then brakes
    moving = Observation(3, 0.05, *m.p_init[2], 1.0, 0.5, coast_s=0.2)  # setpoint: not said
    c.step(Inputs(0.05, own, (moving,) + _everyone(m, 0.05, skip=(3,))))
    r = c.step(Inputs(0.10, own, _everyone(m, 0.10, skip=(3,)),
                      liveliness=(Liveliness(3, False),)))
    assert "neighbour 3 left the mesh, coasted on its last setpoint to a stop" in r.telemetry.reason
    assert r.setpoint.v_m_s > 0.0
    t3 = next(t for t in r.telemetry.tracks if t.source == "3")
    assert t3.state == "left"
    k3 = c._track_of[3]
    x3, v3 = c.batch.tracks.x[k3, :, 0], c.batch.tracks.x[k3, :, 1]
    speed, a = float(np.hypot(*v3)), m.scenario.vehicle.max_accel_m_s2

    def seen(now: float) -> np.ndarray:
        return c.batch.step(BatchInputs(
            now=now, x=np.array([own.x_m]), y=np.array([own.y_m]), heading=np.array([0.0]),
            armed=np.array([True]), guided=np.array([True]),
            link_ok=np.array([True]))).P[c.batch.track_vertex[k3]]

    # 0.45 s after its newest state: 0.2 s on at its speed, then 0.25 s braking
    s = speed * 0.45 - 0.5 * a * 0.25**2
    np.testing.assert_allclose(seen(0.5), x3 + v3 / speed * s, atol=1e-12)
    # long after: where it stopped, 0.2 s of speed plus its braking distance
    stop = speed * 0.2 + speed**2 / (2 * a)
    np.testing.assert_allclose(seen(5.0), x3 + v3 / speed * stop, atol=1e-12)


def test_a_refused_start_is_asked_again_then_returns_to_idle_and_a_lost_link_stops_streaming(
        core):
    """An engage the autopilot refuses is asked again on the next period, ENGAGE_TRIES in all
    (PX4's TEMPORARILY_REJECTED is a "try again"), then the cycle goes back to IDLE."""
    c, m = core
    own = _own(*m.p_init[1], m.theta_init[1])
    not_guided = dataclasses.replace(own, guided=False)
    r = c.step(Inputs(0.0, not_guided, _everyone(m, 0.0), action=Action.START))
    assert r.telemetry.phase == "starting" and r.setpoint.stream
    assert r.setpoint.request == Request.ENGAGE
    t = 0.0
    for _ in range(ph.ENGAGE_TRIES - 1):
        t += 0.05
        r = c.step(Inputs(t, not_guided, _everyone(m, t), request_failed="arm refused"))
        assert r.telemetry.phase == "starting" and r.setpoint.request == Request.ENGAGE
    t += 0.05
    r = c.step(Inputs(t, not_guided, _everyone(m, t), request_failed="arm refused"))
    assert r.telemetry.phase == "idle" and "arm refused" in r.telemetry.reason
    assert r.setpoint.request == Request.NONE
    # a new start has its own tries: refused once, then accepted
    r = c.step(Inputs(0.3, not_guided, _everyone(m, 0.3), action=Action.START))
    r = c.step(Inputs(0.35, not_guided, _everyone(m, 0.35), request_failed="arm refused"))
    assert r.telemetry.phase == "starting" and r.setpoint.request == Request.ENGAGE
    r = c.step(Inputs(0.4, own, _everyone(m, 0.4)))
    assert r.telemetry.phase == "running"
    c.step(Inputs(0.1, own, _everyone(m, 0.1), action=Action.START))
    r = c.step(Inputs(0.15, dataclasses.replace(own, link_ok=False), _everyone(m, 0.15)))
    assert not r.setpoint.stream and "vehicle link lost" in r.telemetry.reason


def test_clock_offsets_move_the_stamps():
    m = build(load_scenario(FIELD))
    a, b = OnboardCore(m, 2), OnboardCore(m, 2)
    own = _own(*m.p_init[1], m.theta_init[1])
    late = (Observation(1, 10.5, 1.0, 2.0, 0.0, 0.0),)
    a.step(Inputs(10.0, own, late, clock_offsets_s={1: 0.5}))
    b.step(Inputs(10.0, own, late))
    ta = next(t for t in a.snapshot().tracks if t.source == "1")
    tb = next(t for t in b.snapshot().tracks if t.source == "1")
    assert ta.age_s == pytest.approx(0.0) and tb.age_s == pytest.approx(-0.5)


def test_a_pilot_takeover_stops_the_stream_at_once_and_waits_for_a_new_start(core):
    c, m = core
    own = _own(*m.p_init[1], m.theta_init[1])
    c.step(Inputs(0.0, own, _everyone(m, 0.0), action=Action.START))
    pilot = dataclasses.replace(own, guided=False, mode="POSCTL", mode_class="pilot")
    r = c.step(Inputs(0.05, pilot, _everyone(m, 0.05)))
    assert r.telemetry.phase == "preempted" and not r.setpoint.stream
    assert r.setpoint.request == Request.NONE
    assert r.telemetry.reason == ("autopilot took over (pilot): mode POSCTL; waiting for a new "
                                  "start")
    r = c.step(Inputs(0.10, own, _everyone(m, 0.10)))  # guided again (not by us): still hands off
    assert r.telemetry.phase == "preempted" and not r.setpoint.stream
    r = c.step(Inputs(0.15, own, _everyone(m, 0.15), action=Action.START))
    assert r.telemetry.phase == "running" and r.setpoint.request == Request.ENGAGE


def test_a_stale_own_state_is_never_commanded_from(core):
    """After a freeze the link's cached vehicle state is old: no setpoint until it is fresh."""
    c, m = core
    own = _own(*m.p_init[1], m.theta_init[1])
    c.step(Inputs(0.0, own, _everyone(m, 0.0), action=Action.START))
    r = c.step(Inputs(3.0, own, _everyone(m, 3.0)))  # the own state is 3 s old
    assert not r.setpoint.stream and "own state 3.0 s old" in r.telemetry.reason
    r = c.step(Inputs(3.05, dataclasses.replace(own, t_s=3.04), _everyone(m, 3.05)))
    assert r.setpoint.stream and r.telemetry.phase == "running"


def _far_neighbour_3(m, t, formation, offset=(25.0, 0.0)):
    """Everyone at their initial positions, neighbour 3 moved by offset (beyond d_max of 2_3)."""
    p3 = m.p_init[2] + np.array(offset)
    return (Observation(0, t, *m.target.position(0.0)),
            Observation(1, t, *m.p_init[0], 0.0, 0.0),
            Observation(3, t, *p3, 0.0, 0.0, formation))


def test_edges_to_a_neighbour_that_left_the_formation_are_released(core):
    """Neighbour 3 flies off beyond d_max of edge 2_3: while it says it is in the formation,
    agent 2 drives back toward it, never increasing the breach (controller rule 12); once it
    says it left (a failsafe return), agent 2 goes on enclosing with its other edges, and the
    reason says so."""
    results = {}
    for formation in (True, False):
        c, m = core
        c = OnboardCore(m, 2)
        own = _own(*m.p_init[1], m.theta_init[1])
        c.step(Inputs(0.0, own, _far_neighbour_3(m, 0.0, formation), action=Action.START))
        results[formation] = c.step(Inputs(0.05, own, _far_neighbour_3(m, 0.05, formation)))
    held, released = results[True], results[False]
    assert held.telemetry.status == "fallback" and "beyond_limits" in held.telemetry.reason
    p, th = m.p_init[1], m.theta_init[1]
    p3 = m.p_init[2] + np.array((25.0, 0.0))
    step = held.setpoint.v_m_s * 0.05 * np.array([math.cos(th), math.sin(th)])
    assert np.linalg.norm(p + step - p3) <= np.linalg.norm(p - p3)
    assert released.telemetry.status not in ("heading_recovery", "fallback")
    assert released.setpoint.v_m_s > 1.0
    assert "neighbour 3 left the formation (its edges released, collision kept)" in \
        released.telemetry.reason


def test_a_released_edge_still_keeps_its_collision_limit():
    """A departed neighbour right in front of the agent, 5 cm beyond d_min: the agent must not
    drive into it (the lower limit of a released edge stays)."""
    from swarm.core.geometry import arc_step

    m = build(load_scenario(FIELD))
    c = OnboardCore(m, 2)
    k = list(m.names).index("2_3")
    p2 = m.p_init[1]
    heading = m.theta_init[1]
    ahead = p2 + (m.d_min[k] + 0.05) * np.array([np.cos(heading), np.sin(heading)])
    obs = (Observation(0, 0.0, *m.target.position(0.0)),
           Observation(1, 0.0, *m.p_init[0], 0.0, 0.0),
           Observation(3, 0.0, *ahead, 0.0, 0.0, False))
    r = c.step(Inputs(0.0, _own(*p2, heading), obs, action=Action.START))
    dt = 1.0 / m.scenario.vehicle.control_rate_hz
    # the next period's arc keeps at least d_min from it
    assert r.telemetry.phase == "running"
    x, y, _ = arc_step(p2[0], p2[1], heading, r.setpoint.v_m_s, r.setpoint.w_rad_s, dt)
    assert np.hypot(x - ahead[0], y - ahead[1]) >= m.d_min[k]
    # without the neighbour there, the same agent would drive forward faster
    far = obs[:2] + (Observation(3, 0.0, *m.p_init[2], 0.0, 0.0, False),)
    r2 = OnboardCore(m, 2).step(Inputs(0.0, _own(*p2, heading), far, action=Action.START))
    assert r2.setpoint.v_m_s > r.setpoint.v_m_s


def test_an_agent_started_beyond_a_hard_limit_drives_back_inside():
    """Controller rule 12: vehicle 1 started again 18 m from the target (d_max 15 m), its
    target driving away at 1.6 m/s: it drives back (the breached edge shrinks every second, no
    other edge leaves its limits) and is inside within 4 s; it used to stand still, the law
    not being defined there (chaos run: 1_0 from 18 m to 31 m)."""
    m = build(load_scenario(FIELD))
    c = OnboardCore(m, 1)
    assert c.neighbours == [2]
    x, y, th = 31.8, 10.8, -1.08

    def seen(t):
        return (Observation(0, t, 38.9 + t, -6.0 - 1.2 * t),
                Observation(2, t, 35.0, 2.0, 0.0, 0.0),
                *[Observation(j, t, *p, 0.0, 0.0) for j, p in ((3, (40.0, 0.0)),
                                                              (4, (44.0, 3.0)),
                                                              (5, (36.0, 14.0)))])

    r = c.step(Inputs(0.0, _own(x, y, th), seen(0.0), action=Action.START))
    d10 = [next(e.d_m for e in r.telemetry.edges if e.name == "1_0")]
    k_1_0 = m.names.index("1_0")
    assert d10[0] > m.d_max[k_1_0]
    for k in range(1, 81):
        t = 0.05 * k
        v, w = r.setpoint.v_m_s, r.setpoint.w_rad_s
        x, y, th = x + v * 0.05 * math.cos(th), y + v * 0.05 * math.sin(th), th + w * 0.05
        r = c.step(Inputs(t, dataclasses.replace(_own(x, y, th), t_s=t), seen(t)))
        edges = {e.name: e.d_m for e in r.telemetry.edges}
        assert edges["1_2"] > m.d_min[m.names.index("1_2")]
        if k % 20 == 0:
            d10.append(edges["1_0"])
    assert all(b < a for a, b in zip(d10, d10[1:])), d10
    assert d10[-1] < m.d_max[k_1_0], d10


def test_overload_is_counted_against_its_budget():
    """Overloaded: more than 10 % of the last 40 periods late (> 1.5 dt); on time, a few late,
    or one long period (the watchdog's zero setpoint covers it) is not."""
    from swarm.field.agent import overloaded

    dt = 0.05
    assert overloaded([dt] * 200, dt) == (False, "")
    assert not overloaded([dt] * 36 + [0.08] * 4, dt)[0]  # 4 of 40: at the budget
    over, why = overloaded([0.08] * 4 + [0.12] + [dt] * 35, dt)
    assert over and why == ("5 of the last 40 control periods late, 1 beyond the watchdog, "
                            "longest 0.12 s (period 0.05 s)")
    # late long ago and on time since: the window has moved on
    assert not overloaded([0.08] * 20 + [dt] * 40, dt)[0]
    assert not overloaded([dt] * 39 + [1.0], dt)[0]
    assert overloaded([], dt) == (False, "")


def test_a_late_step_lengthens_the_proof_horizon_until_it_leaves_the_window(core):
    """The core judges its own step times (so a replay proves as the agent did): on time, the
    Limits' horizon exactly (the deployed simulator's steps keep its arithmetic); after a step
    0.2 s late, 0.25 s; LATE_WINDOW punctual periods later, back; a clock that goes back judges
    nothing."""
    from swarm.core import controller as ctl

    c, m = core
    ctrl = c.batch.controller
    base = ctrl.horizon_s
    assert base == ctl.HOLD_PERIODS * c.batch.dt
    t = 100.0

    def at(now):
        c.step(Inputs(now, _own(*m.p_init[1], m.theta_init[1]), _everyone(m, now)))

    for _ in range(5):
        t += c.batch.dt
        at(t)
    assert ctrl.horizon_s == base
    t += 0.2
    at(t)
    assert ctrl.horizon_s == pytest.approx(0.2 + c.batch.dt)
    for _ in range(ctl.LATE_WINDOW - 1):
        t += c.batch.dt
        at(t)
    assert ctrl.horizon_s == pytest.approx(0.2 + c.batch.dt)
    t += c.batch.dt
    at(t)
    assert ctrl.horizon_s == base
    at(t + 0.2)
    at(t - 1.0)  # back: the late period is forgotten with the rest
    at(t - 1.0 + c.batch.dt)
    assert ctrl.horizon_s == base


def test_a_core_planning_ahead_plans_as_one_told_it_is_later():
    """OnboardCore.plan_ahead(d): each command is planned for d s after now (the autopilot's
    loop acts on it then): the same setpoints as a core stepped at now + d with the same own
    states (each d s older, carried there by its velocity and turn rate), to the rounding of
    the ages' sums."""
    m = build(load_scenario(FIELD))
    ahead, plain, now = OnboardCore(m, 2), OnboardCore(m, 2), OnboardCore(m, 2)
    ahead.plan_ahead(0.02)
    rng = np.random.default_rng(4)
    p, th = m.p_init[1].copy(), float(m.theta_init[1])
    moved = differs = 0
    for k in range(60):
        t = 0.05 * k
        p = p + rng.normal(0.0, 0.02, 2) + 0.05 * np.array([math.cos(th), math.sin(th)])
        th += float(rng.normal(0.0, 0.05))
        own = OwnState(t - 0.01, *p, th, 0.4 * math.cos(th), 0.4 * math.sin(th), True, True,
                       True)
        obs = _everyone(m, t - 0.03)
        act = Action.START if k == 1 else Action.NONE
        a = ahead.step(Inputs(t, own, obs, action=act)).setpoint
        b = plain.step(Inputs(t + 0.02, own, obs, action=act)).setpoint
        assert (a.stream, a.request) == (b.stream, b.request), k
        assert (a.v_m_s, a.w_rad_s) == pytest.approx((b.v_m_s, b.w_rad_s), rel=1e-9,
                                                     abs=1e-12), k
        moved += a.stream and a.v_m_s != 0.0
        c = now.step(Inputs(t, own, obs, action=act)).setpoint
        differs += abs(c.w_rad_s - a.w_rad_s) > 1e-6
    assert moved > 10  # it drove: the comparison is not of zero setpoints
    assert differs > 5  # and planning for 20 ms later is not planning for now
    for bad in (-0.01, math.nan, math.inf, 0.5):
        with pytest.raises(ValueError, match="plan-ahead"):
            ahead.plan_ahead(bad)


def test_the_loop_delay_planned_for_is_each_autopilots_loop_period():
    from swarm.vehicle import flavours as fl

    assert fl.flavour("ardupilot-rover").loop_delay_s({}) == 1.0 / 50.0  # SCHED_LOOP_RATE 50
    assert fl.flavour("ardupilot-rover").loop_delay_s({"SCHED_LOOP_RATE": 400.0}) == 0.0025
    assert fl.flavour("ardupilot-rover").loop_rate_params == ("SCHED_LOOP_RATE",)
    assert fl.flavour("px4-rover").loop_delay_s({}) == 0.01  # the rover module's 100 Hz
    assert fl.flavour("px4-copter").loop_delay_s({}) == 0.0  # not modelled
