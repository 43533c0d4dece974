"""STATUSTEXT chunks reassembled (known values, as each autopilot sends them)."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from swarm.vehicle.statustext import CHUNK, Reassembler

LONG = "Arming denied: Resolve system health failures first"  # 51 characters


def _chunks(text: str) -> list[str]:
    return [text[i:i + CHUNK] for i in range(0, len(text), CHUNK)] or [""]


def test_a_short_text_is_whole_at_once():
    r = Reassembler()
    assert r.add("Armed", 0, 0) == ["Armed"]
    assert r.add("Disarmed", 7, 0) == ["Disarmed"]  # PX4 numbers every text


def test_a_long_text_is_joined_from_its_chunks():
    r = Reassembler()
    first, rest = _chunks(LONG)
    assert r.add(first, 3, 0) == []
    assert r.add(rest, 3, 1) == [LONG]


def test_a_full_last_chunk_is_ended_by_the_next_text_or_an_empty_chunk():
    r = Reassembler()
    hundred = "x" * 100
    a, b = _chunks(hundred)
    assert r.add(a, 4, 0) == [] and r.add(b, 4, 1) == []
    assert r.add("next", 5, 0) == [hundred, "next"]  # PX4: no empty last chunk
    assert r.add(a, 6, 0) == [] and r.add(b, 6, 1) == []
    assert r.add("", 6, 2) == [hundred]  # ArduPilot's terminating chunk


def test_a_lost_last_chunk_does_not_swallow_the_next_text():
    r = Reassembler()
    first, _ = _chunks(LONG)
    assert r.add(first, 8, 0) == []
    assert r.add("Armed", 9, 0) == [first, "Armed"]


@given(st.lists(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126),
                        min_size=1, max_size=180), min_size=1, max_size=8))
def test_texts_chunked_with_ids_come_back_whole_and_in_order(texts):
    r = Reassembler()
    out = []
    for k, text in enumerate(texts, start=1):
        for seq, c in enumerate(_chunks(text)):
            out += r.add(c, k, seq)
    out += r.add("end", len(texts) + 1, 0)  # ends a text whose last chunk was full
    assert out == texts + ["end"]
