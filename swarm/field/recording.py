"""Input recordings of an agent (``swarm agent --record FILE``) and their reader (replay).

Format, version 1: a sequence of frames, each a 4-byte little-endian length followed by that
many bytes of msgpack (msgspec). The first frame is a ``Header``; every further frame is a
``Step``: everything the agent's onboard core got in one control period (the raw mesh samples
with their key and receive time, liveliness changes, the own-vehicle state, the result of the
last vehicle request, the clock offsets in force) and the setpoint the core produced. A frame
cut short (the process was killed mid-write) ends the recording. The file is flushed every
``FLUSH_EVERY`` steps and on every exit path.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator
from pathlib import Path

import msgspec

from swarm.errors import RecordingError

VERSION = 1
FLUSH_EVERY = 20


class Header(msgspec.Struct, tag="header"):
    version: int
    agent: int
    swarm: str
    scenario_sha256: str
    scenario: str  # the scenario file's text


class Own(msgspec.Struct, array_like=True):
    t_s: float
    x_m: float
    y_m: float
    heading_rad: float
    vx_m_s: float
    vy_m_s: float
    armed: bool
    guided: bool
    link_ok: bool
    mode: str
    mode_class: str
    z_m: float = 0.0
    vz_m_s: float = 0.0
    landed: bool = True
    fix_type: int = -1
    pos_std_m: float = math.nan


class Sample(msgspec.Struct, array_like=True):
    rx_s: float  # agent clock
    key: str
    payload: bytes


class Step(msgspec.Struct, tag="step"):
    now: float
    own: Own | None
    samples: list[Sample]
    alive: list[tuple[str, bool]]
    request_failed: str
    offsets: dict[str, float]
    v_m_s: float  # the core's output
    w_rad_s: float
    stream: bool
    request: int
    vz_m_s: float = 0.0
    plan_ahead_s: float = 0.0  # the core's plan-ahead (OnboardCore.plan_ahead) this step
    # what the autopilot lowered the core's limits to (OnboardCore.autopilot_limits; older
    # recordings: none)
    autopilot_limits: tuple[float, ...] = (math.inf,) * 4


Frame = Header | Step
_enc = msgspec.msgpack.Encoder()
_dec = msgspec.msgpack.Decoder(Frame)


class Writer:
    """Appends frames to a file; a context manager that always flushes and closes."""

    def __init__(self, path: str | Path, header: Header) -> None:
        self._fh = open(path, "wb")  # noqa: SIM115 - closed in close(), on every exit path
        self._n = 0
        self.write(header)

    def write(self, frame: Frame) -> None:
        data = _enc.encode(frame)
        self._fh.write(struct.pack("<I", len(data)) + data)
        self._n += 1
        if self._n % FLUSH_EVERY == 0:
            self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()

    def __enter__(self) -> Writer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read(path: str | Path) -> tuple[Header, Iterator[Step]]:
    """The header and the steps of a recording (a truncated last frame is ignored)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise RecordingError(f"cannot read {path}: {exc.strerror or exc}") from None
    frames = list(_frames(data, path))
    if not frames or not isinstance(frames[0], Header):
        raise RecordingError(f"{path}: not an agent input recording (no header)")
    h = frames[0]
    if h.version != VERSION:
        raise RecordingError(f"{path}: recording version {h.version}, this reader knows {VERSION}")
    return h, iter([f for f in frames[1:] if isinstance(f, Step)])


def _frames(data: bytes, path: str | Path) -> Iterator[Frame]:
    off = k = 0
    while off + 4 <= len(data):
        (n,) = struct.unpack_from("<I", data, off)
        if off + 4 + n > len(data):
            return
        try:
            yield _dec.decode(data[off + 4:off + 4 + n])
        except msgspec.DecodeError as exc:  # ValidationError is one
            raise RecordingError(f"{path}: frame {k} (byte {off}) is damaged ({exc}); the "
                                 f"recording cannot be replayed from there") from None
        off += 4 + n
        k += 1
