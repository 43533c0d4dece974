"""When a setpoint stream that lapsed may resume: the rule both vehicle links share.

A stream lapsed when the autopilot got no setpoint for its own setpoint timeout (COM_OF_LOSS_T,
GUID_TIMEOUT): our whole process stood still (SIGSTOP, a stolen vCPU, swap), or our loop did.
PX4 is then in its setpoint-loss hold, a mode *fallback* that the next setpoint ends
(docs/vehicle.md): the first step of a thawed agent, which has not read its autopilot's
heartbeats yet and still sees OFFBOARD, would silently take its vehicle back. So after a lapse
nothing is sent until a heartbeat read at least MODE_READ_AFTER_S after the lapse was noticed
shows the vehicle still in its guided mode: the heartbeats queued in the socket during a freeze
are read within milliseconds of the thaw and show the mode of before. ArduPilot stays GUIDED
after its own timeout's stop, so there the stream resumes within about a second (1 Hz
heartbeats); a PX4 vehicle in HOLD stays refused and its agent, reading HOLD, hands off.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

MODE_READ_AFTER_S = 0.25


class Verdict(Enum):
    SEND = "send"  # no lapse
    LAPSED = "lapsed"  # a lapse noticed now: not sent
    WAIT = "wait"  # still waiting for a heartbeat read after the lapse: not sent
    RESUMED = "resumed"  # the guided mode read after the lapse: sent, the lapse is over


@dataclass
class Lapse:
    """One link's lapse state (monotonic seconds)."""

    noticed_at: float | None = None

    def check(self, now: float, quiet_s: float, timeout_s: float, mode_read_t: float,
              guided: bool) -> Verdict:
        """May a setpoint go at ``now``: ``quiet_s`` the time the autopilot has had none
        (0 when the stream is not engaged), ``timeout_s`` its setpoint timeout, ``mode_read_t``
        when the newest heartbeat was read and ``guided`` whether it showed the guided mode."""
        if self.noticed_at is None:
            if quiet_s < timeout_s:
                return Verdict.SEND
            self.noticed_at = now
            return Verdict.LAPSED
        if guided and mode_read_t >= self.noticed_at + MODE_READ_AFTER_S:
            self.noticed_at = None
            return Verdict.RESUMED
        return Verdict.WAIT

    def clear(self) -> None:
        """The vehicle taken anew (start_guided) or deliberately let go (hold, land, RTL)."""
        self.noticed_at = None

    @property
    def lapsed(self) -> bool:
        return self.noticed_at is not None
