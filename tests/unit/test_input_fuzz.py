"""Seeded fuzz of the files and sentences a user or a device hands us: a chaos plan, a
scenario, a fleet file, NMEA sentences with valid checksums. Whatever the mutation, the answer
is a ConfigError (files) or a counted, dropped sentence: never another exception, never a
non-finite fix. (The session that wrote these found ~10 tracebacks and a source-killing
sentence with the same mutations.)"""

from __future__ import annotations

import math
import random
import re
import shutil
from functools import reduce

import pytest

from swarm.errors import SwarmError
from tests.conftest import ROOT

VALUES = ["nan", "inf", "-inf", "-1", "0", "1e308", "1e-300", '"x"', '""', "[]", "[1]",
          "[1, 2, 3]", "{}", "true", "99", "2.7", "-0.0", "[nan, 0]", '"kill"', "70000"]


def _mutants(path, n: int, seed: int):
    """n variants of a TOML file: one to three key lines given another value, or dropped."""
    lines = path.read_text().splitlines()
    keys = [i for i, ln in enumerate(lines) if re.match(r"\s*[a-z_]+\s*=", ln)]
    rng = random.Random(seed)
    for _ in range(n):
        out = list(lines)
        for _ in range(rng.randint(1, 3)):
            i = rng.choice(keys)
            out[i] = "" if rng.random() < 0.15 else f"{out[i].split('=')[0]}= {rng.choice(VALUES)}"
        yield "\n".join(out) + "\n"


def test_a_mutated_chaos_plan_is_loaded_or_a_config_error(tmp_path):
    from swarm.field import chaos

    p = tmp_path / "plan.toml"
    for text in _mutants(ROOT / "configs" / "chaos" / "default.toml", 1500, 1):
        p.write_text(text)
        try:
            chaos.load_plan(p, 5)
        except SwarmError:
            pass


def test_a_mutated_scenario_is_checked_or_a_config_error(tmp_path):
    from swarm import check
    from swarm.config import load_scenario
    from swarm.scenario import build

    p = tmp_path / "s.toml"
    for text in _mutants(ROOT / "configs" / "soak.toml", 300, 2):
        p.write_text(text)
        try:
            check.run_checks(build(load_scenario(p)), "deployed")
        except SwarmError:
            pass


def test_a_mutated_fleet_is_rendered_or_a_config_error(tmp_path):
    from swarm.field import fleet

    shutil.copy(ROOT / "configs" / "paper-field.toml", tmp_path / "paper-field.toml")
    p = tmp_path / "fleet.toml"
    for text in _mutants(ROOT / "configs" / "fleet-local.toml", 400, 3):
        p.write_text(text)
        try:
            fleet.load_fleet(p)
        except SwarmError:
            pass


def _checksummed(body: str) -> str:
    return f"${body}*{reduce(lambda a, c: a ^ ord(c), body, 0):02X}"


@pytest.fixture
def nmea(tmp_path):
    from swarm.config import load_scenario
    from swarm.field.nmea_source import NmeaTarget

    f = tmp_path / "empty.nmea"
    f.write_text("")
    src = NmeaTarget(str(f), load_scenario(ROOT / "configs" / "paper-field.toml").site.datum)
    yield src
    src.close()


def test_nmea_sentences_with_impossible_fields_are_dropped_and_counted(nmea):
    gga = "GPGGA,120000.00,4723.8645200,N,00832.7356400,E,4,20,0.6,488.0,M,47.0,M,,"
    gst = "GPGST,120000.00,0.01,0.012,0.010,45.0,0.013,0.011,0.02"
    fields = ["", "abc", "nan", "inf", "-1", "9999", "1e309", "-0", "99.999", "N", "Q", "00",
              "04700.0000000"]
    rng = random.Random(4)
    for _ in range(3000):
        f = rng.choice([gga, gst]).split(",")
        for _ in range(rng.randint(1, 3)):
            f[rng.randrange(1, len(f))] = rng.choice(fields)
        nmea.line(_checksummed(",".join(f)))
        for fix in nmea.poll():
            assert math.isfinite(fix.x_m) and math.isfinite(fix.y_m)
            assert math.isfinite(fix.pos_std_m) and fix.pos_std_m >= 0.0
            assert math.hypot(fix.x_m, fix.y_m) <= 100_000.0
    assert nmea.bad_lines > 0 and nmea.received > 0  # both kinds were met
