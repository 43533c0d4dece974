"""pymavlink, configured before its first import: MAVLink 2 framing and the ``all`` dialect.

``all`` (pymavlink's own default from 2.4.50; ``ardupilotmega`` before) is the one whose
messages include ``development.xml``'s CURRENT_MODE, PX4's mode as it changes
(``flavours.Flavour.mode_stream``). Import ``mavutil`` from here, never pymavlink directly, so
every process that speaks MAVLink (links, mock vehicles, the target source) decodes the same set.
"""

import os

os.environ.setdefault("MAVLINK20", "1")
os.environ.setdefault("MAVLINK_DIALECT", "all")
from pymavlink import mavutil  # noqa: E402

__all__ = ["mavutil"]
