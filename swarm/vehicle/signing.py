"""MAVLink 2 signing state that a link's sending and receiving threads can share.

pymavlink keeps one outgoing signing timestamp per connection: ``pack`` stamps a message with it
and then adds 1, and ``check_signature`` raises it to a newer timestamp heard from the peer
(``timestamp = max(timestamp, heard)``, so that ours keeps up with the autopilot's clock). Both
are read-modify-writes without a lock. With the receiving thread's max computed before, and
written after, a send in another thread, the timestamp goes back, the next message repeats one
the peer has seen and the peer drops it ("old timestamp": seen in a 60 s SITL run, one
setpoint). ``share_between_threads`` makes the timestamp move only forward, under a lock.
"""

from __future__ import annotations

import threading
from typing import Any


class _ForwardTimestamp:
    """A data descriptor: every assignment keeps the larger of the old and the new value."""

    def __get__(self, obj: Any, owner: type | None = None) -> Any:
        return self if obj is None else obj.__dict__["_forward_timestamp"]

    def __set__(self, obj: Any, value: int) -> None:
        with obj.__dict__["_forward_lock"]:
            obj.__dict__["_forward_timestamp"] = max(obj.__dict__["_forward_timestamp"], value)


_classes: dict[type, type] = {}


def share_between_threads(mav: Any) -> None:
    """Make ``mav.signing.timestamp`` (a pymavlink ``MAVLink`` object's) never go back."""
    sig = mav.signing
    base = type(sig)
    if getattr(base, "forward_only", False):
        return
    if base not in _classes:
        _classes[base] = type(f"Forward{base.__name__}", (base,),
                              {"timestamp": _ForwardTimestamp(), "forward_only": True})
    sig.__dict__["_forward_lock"] = threading.Lock()
    sig.__dict__["_forward_timestamp"] = sig.__dict__.pop("timestamp", 0)
    sig.__class__ = _classes[base]
