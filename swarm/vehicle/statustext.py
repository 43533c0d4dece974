"""STATUSTEXT chunks back into the autopilot's text (MAVLink 2 ``id`` and ``chunk_seq``).

Both autopilots split a text longer than the 50-character field into chunks sharing one
``id``; a chunk shorter than 50 characters (the field padded with NULs) ends the text, and
``id`` 0 marks a text of one chunk (MAVLink common ``STATUSTEXT``; PX4
``src/modules/mavlink/streams/STATUSTEXT.hpp`` numbers every text, from 0, and sends no empty
last chunk after a full one; ArduPilot ``GCS_Common.cpp`` ``send_textv`` numbers only long
texts). pymavlink hands the field over as text cut at its first NUL.
"""

from __future__ import annotations

CHUNK = 50  # characters in STATUSTEXT.text


class Reassembler:
    """Feed chunks in arrival order; each call returns the texts completed by it (oldest
    first): a text whose last chunk was lost or was full (PX4, a multiple of 50 characters) is
    completed by the next text's first chunk."""

    def __init__(self) -> None:
        self._id: int | None = None
        self._parts: list[str] = []

    def add(self, text: str, text_id: int = 0, chunk_seq: int = 0) -> list[str]:
        out = []
        if self._id is not None and (text_id != self._id or chunk_seq == 0):
            out.append("".join(self._parts))  # a new text began: the pending one is whole
            self._id, self._parts = None, []
        if len(text) < CHUNK or (text_id == 0 and chunk_seq == 0):
            whole = "".join(self._parts) + text
            self._id, self._parts = None, []
            if whole:  # an empty chunk only ends a text (ArduPilot after a full one)
                out.append(whole)
        else:
            self._id = text_id
            self._parts.append(text)
        return out
