"""The Foxglove view's pure parts: colours by margin, one reporter per edge, headings in
LocationFix's convention, recording lines back to messages, the shipped layout."""

from __future__ import annotations

import json
import math

import foxglove
import msgspec
import pytest

from swarm.config import load_scenario
from swarm.field.foxglove_view import (
    FoxgloveView,
    edge_reporter,
    fix_heading_deg,
    layout,
    margin_rgba,
    message_from_record,
)
from swarm.mesh import messages as msg
from swarm.scenario import build
from tests.conftest import ROOT

FIELD = build(load_scenario(ROOT / "configs" / "paper-field.toml"))


def test_margin_colours_change_at_one_metre_and_half_a_metre():
    green, amber, red = (0.1, 0.75, 0.2, 1.0), (1.0, 0.65, 0.0, 1.0), (0.9, 0.1, 0.1, 1.0)
    assert margin_rgba(5.0) == margin_rgba(1.0) == green
    assert margin_rgba(0.99) == margin_rgba(0.5) == amber
    assert margin_rgba(0.49) == margin_rgba(-3.0) == red


@pytest.mark.parametrize(("name", "agent"), [("3_0", 3), ("1_2", 1), ("4_5", 4)])
def test_each_edge_has_one_reporter(name, agent):
    assert edge_reporter(name) == agent


@pytest.mark.parametrize(("enu_deg", "fix_deg"), [(0, 90), (90, 0), (180, 270), (-90, 180),
                                                   (45, 45), (360, 90)])
def test_location_fix_heading_is_clockwise_from_north(enu_deg, fix_deg):
    assert fix_heading_deg(math.radians(enu_deg)) == pytest.approx(fix_deg)


def test_a_view_writes_every_kind_of_channel_to_mcap(tmp_path):
    from mcap.reader import make_reader

    ctx = foxglove.Context()
    v = FoxgloveView(FIELD, ctx)
    with foxglove.open_mcap(tmp_path / "v.mcap", context=ctx):
        v.feed(msg.AgentState(1, 1, 1, 10.0, 1.0, 2.0, 0.0, 0.0, 0.3, "running"), 10.0)
        v.feed(msg.TargetObs(1, 1, 10.1, 0.0, 0.0), 10.1)
        v.feed(msg.Telemetry(1, 1, 1, 10.2, "running", "nominal", "", [
            msg.EdgeTelemetry("1_0", 10.0, 2.0, 0.1), msg.EdgeTelemetry("1_2", 8.0, 3.0, 0.2)],
            [], 0.0, 0.05, 0.0, 0, True, heading_err_rad=math.nan), 10.5)
        v.feed(msg.Ack(1, 1, 7, 10.6, "hold", "operator", True, "", "holding"), 10.6)
    with open(tmp_path / "v.mcap", "rb") as fh:
        got = {ch.topic: (sch.name, json.loads(m.data) if sch.encoding == "jsonschema" else None)
               for sch, ch, m in make_reader(fh).iter_messages()}
    assert got["/vehicle/1/fix"][0] == "foxglove.LocationFix"
    assert got["/formation"][0] == "foxglove.SceneUpdate"
    assert got["/log"][0] == "foxglove.Log"
    k = FIELD.names.index("1_0")
    assert got["/edge/1_0"][1]["d_star_m"] == pytest.approx(float(FIELD.d_star[k]))
    assert "/edge/1_2" in got  # reported by agent 1, its lower end
    assert got["/agent/1"][1]["heading_err_deg"] is None  # NaN is null in JSON
    assert got["/swarm"][1]["smallest_margin_edge"] == "1_0"


def test_recording_lines_become_messages_again():
    for m in (msg.AgentState(1, 2, 3, 4.0, 5.0, 6.0, 0.1, 0.2, 0.3, "running", 1.0, 0.02),
              msg.Telemetry(1, 2, 3, 4.0, "running", "nominal", "", [msg.EdgeTelemetry(
                  "2_0", 10.0, 4.0, 0.1)], [], 0.0, 0.05, 0.001, 0, True)):
        body = json.loads(json.dumps({**msgspec.to_builtins(m), "type": type(m).__name__}))
        back = message_from_record(body)
        assert type(back) is type(m) and back.agent == m.agent
    assert message_from_record({"type": "invalid", "error": "x"}) is None


def test_the_shipped_layout_is_the_generated_one():
    shipped = json.loads((ROOT / "configs" / "foxglove-layout.json").read_text())
    assert shipped == json.loads(layout(FIELD))
    text = json.dumps(shipped)
    for topic in ("/target/fix", "/edge/3_0.d_m", "/agent/5.heading_err_deg", "/log"):
        assert topic in text
