"""The agent's input recording: what is written reads back; a damaged file is a clear error."""

from __future__ import annotations

import struct

import pytest

from swarm.errors import RecordingError
from swarm.field import recording as rec


def _write(path, n: int) -> None:
    with rec.Writer(path, rec.Header(rec.VERSION, 2, "s", "ab" * 32, "name = 's'\n")) as w:
        for k in range(n):
            w.write(rec.Step(0.05 * k, None, [rec.Sample(0.05 * k, "swarm/s/state/1", b"x")],
                             [("1", True)], "", {"1": 0.001}, 0.5, 0.1, True, 0))


def test_what_is_written_reads_back_and_a_cut_last_frame_is_left_out(tmp_path):
    p = tmp_path / "a.inputs"
    _write(p, 5)
    h, steps = rec.read(p)
    steps = list(steps)
    assert h.agent == 2 and len(steps) == 5 and steps[3].now == pytest.approx(0.15)
    p.write_bytes(p.read_bytes()[:-3])  # the agent killed mid-write
    assert len(list(rec.read(p)[1])) == 4


def test_a_damaged_frame_names_where_it_is(tmp_path):
    """Found by fuzzing ``swarm replay``: a damaged frame was a msgspec traceback."""
    p = tmp_path / "a.inputs"
    _write(p, 5)
    data = bytearray(p.read_bytes())
    off = 0
    for _ in range(5):  # the header and four steps: to the fifth frame
        off += 4 + struct.unpack_from("<I", data, off)[0]
    data[off + 4:off + 12] = b"\xc1" * 8  # its body's first bytes; 0xc1: never used in msgpack
    p.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"a\.inputs: frame 5 \(byte \d+\) is damaged .*"
                                             r"cannot be replayed from there"):
        rec.read(p)
    p.write_bytes(b"\x03\x00\x00\x00abc")
    with pytest.raises(RecordingError, match="frame 0 .* is damaged"):
        rec.read(p)


def test_a_what_if_with_another_number_of_agents_is_refused(tmp_path):
    """It replayed a 5-agent recording through a 4-agent scenario without a word (the fifth
    vehicle's states ignored, its collision distance with them)."""
    from swarm.errors import ConfigError
    from swarm.field import replay
    from tests.conftest import ROOT

    field = (ROOT / "configs" / "paper-field.toml").read_text()
    p = tmp_path / "agent_2.inputs"
    with rec.Writer(p, rec.Header(rec.VERSION, 2, "paper-field", "ab" * 32, field)):
        pass
    four = field.replace("separation_deg = [65, 75, 75, 80, 65]",
                         "separation_deg = [90, 90, 90, 90]")
    i, j = four.rfind("[[agents]]"), four.find("[vehicle]")
    four = four[:i] + four[j:]  # the fifth [[agents]] table out
    four = four.replace("neighbor_max_range = [12, 15, 15, 12]", "neighbor_max_range = 15")
    four = four.replace("neighbor_min_distance = [0.6, 0.6, 1, 1]", "neighbor_min_distance = 0.6")
    (tmp_path / "four.toml").write_text(four)
    with pytest.raises(ConfigError, match="4 agents, the recording's swarm 5"):
        replay.core_inputs(p, 2, str(tmp_path / "four.toml"))
    core, steps = replay.core_inputs(p, 2, str(ROOT / "configs" / "paper-field.toml"))
    assert steps == []


def test_the_first_steps_settings_are_the_replays_and_bad_ones_are_a_clear_error(tmp_path):
    """The plan-ahead and the autopilot's limits of the first step set the replay's core (an
    agent whose autopilot lowered its limits replayed without them mismatched); a recording
    whose settings no core takes is a RecordingError, not a traceback."""
    import math

    from swarm.field import replay
    from tests.conftest import ROOT

    field = (ROOT / "configs" / "paper-field.toml").read_text()

    def one(path, **kw) -> None:
        with rec.Writer(path, rec.Header(rec.VERSION, 2, "paper-field", "ab" * 32, field)) as w:
            w.write(rec.Step(0.0, None, [], [], "", {}, 0.0, 0.0, False, 0, **kw))

    p = tmp_path / "a.inputs"
    one(p, plan_ahead_s=0.02, autopilot_limits=(1.8, math.inf, 1.0, math.inf))
    core, steps = replay.core_inputs(p, 2)
    assert len(steps) == 1 and core.batch.ahead_s == 0.02
    assert core.speed_m_s == 1.8 and core.braking_m_s2 == 1.0
    assert core.autopilot_limits == (1.8, math.inf, 1.0, math.inf)
    for kw in ({"autopilot_limits": (1.0, 2.0)}, {"plan_ahead_s": 5.0}):
        one(p, **kw)
        with pytest.raises(RecordingError, match="first step's settings cannot be replayed"):
            replay.core_inputs(p, 2)
