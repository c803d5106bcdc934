"""What the hooks need to know about a WAV without decoding it: its length, from the RIFF header
(Python's `wave` module refuses float and WAVE_FORMAT_EXTENSIBLE files, which DAWs write)."""

from __future__ import annotations

import struct

from .errors import FormatError


def wav_seconds(path: str) -> float:
    """The duration of a WAV file in seconds."""
    try:
        with open(path, "rb") as f:
            head = f.read(12)
            if len(head) < 12 or head[:4] not in (b"RIFF", b"RF64") or head[8:12] != b"WAVE":
                raise FormatError(path, "not a WAV file (no RIFF/WAVE header)")
            rate = block_align = 0
            while True:
                chunk = f.read(8)
                if len(chunk) < 8:
                    break
                cid, size = chunk[:4], struct.unpack("<I", chunk[4:])[0]
                if cid == b"fmt ":
                    fmt = f.read(size + (size & 1))
                    if len(fmt) < 16:
                        raise FormatError(path, "truncated fmt chunk")
                    _, _, rate, _, block_align = struct.unpack("<HHIIH", fmt[:14])
                elif cid == b"data":
                    if not rate or not block_align:
                        raise FormatError(path, "data chunk before the fmt chunk")
                    if size == 0xFFFFFFFF or head[:4] == b"RF64":
                        raise FormatError(path, "RF64 (over 4 GiB) WAVs are not supported")
                    return size / block_align / rate
                else:
                    f.seek(size + (size & 1), 1)
    except OSError as e:
        raise FormatError(path, f"cannot read: {e.strerror or e}") from None
    raise FormatError(path, "no data chunk: the WAV holds no audio")
