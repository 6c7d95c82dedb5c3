"""Messages published as CDR bytes patched in place, not built field by field.

rclpy converts a Python message to C and serializes it on every publish; for
the simulator's fixed-layout messages (the same joint names, frame id and
array lengths every time) only the stamp and the float64 values change. A
template serializes the message once with rclpy and remembers where those
fields sit in the bytes; each sample then packs its values there with
`struct` and is published as bytes (rclpy's Publisher.publish takes
serialized messages). Measured here: a JointState publish goes from about
25 to 11 us. The offsets are found, not computed by hand: the template is
serialized with marker values and each marker is looked up in the bytes, so
the layout stays rclpy's. test_cdr_template checks, for random values, that
the bytes deserialize to the message filled the slow way, at the length
rclpy.serialization.serialize_message gives it.
"""
from __future__ import annotations

import struct
from typing import Callable

from rclpy.serialization import serialize_message

# Distinct bit patterns that no other part of the messages contains.
SEC_MARKER = 0x1A2B3C4D
NANOSEC_MARKER = 0x0F1E2D3C  # < 1e9, a valid nanosec
STAMP = struct.Struct('<iI')
DOUBLE = struct.Struct('<d')


def _marker(index: int) -> float:
    return -1.2345678901234567e-7 * (index + 1) - 987.654321


class CdrTemplate:
    """`fill(message, stamp, values)` sets a message's stamp (a
    builtin_interfaces Time; it may be in several headers, as in a
    MarkerArray) and its `count` float64 values the slow way; pack(sec,
    nanosec, values) returns the same message's CDR bytes fast."""

    def __init__(self, message_type, fill: Callable, count: int):
        from builtin_interfaces.msg import Time
        message = message_type()
        markers = [_marker(i) for i in range(count)]
        fill(message, Time(sec=SEC_MARKER, nanosec=NANOSEC_MARKER), markers)
        data = serialize_message(message)
        if data[:2] != b'\x00\x01':
            raise RuntimeError(f'{message_type.__name__}: not little-endian CDR '
                               f'(encapsulation {data[:4].hex()}); publish messages instead')
        self.buffer = bytearray(data)
        self.stamp_offsets = self._find_all(STAMP.pack(SEC_MARKER, NANOSEC_MARKER), 'stamp')
        offsets = [self._find(DOUBLE.pack(marker)) for marker in markers]
        # Consecutive values that sit side by side are packed by one call.
        self.groups = []  # (struct, offset, first value index, value count)
        start = 0
        for i in range(1, count + 1):
            if i == count or offsets[i] != offsets[i - 1] + 8:
                self.groups.append((struct.Struct(f'<{i - start}d'), offsets[start], start, i))
                start = i

    def _find(self, pattern: bytes) -> int:
        offsets = self._find_all(pattern, 'float64')
        if len(offsets) != 1:
            raise RuntimeError('marker not found exactly once in the template message')
        return offsets[0]

    def _find_all(self, pattern: bytes, what: str) -> list[int]:
        offsets, offset = [], self.buffer.find(pattern)
        while offset >= 0:
            offsets.append(offset)
            offset = self.buffer.find(pattern, offset + 1)
        if not offsets:
            raise RuntimeError(f'{what} marker not found in the template message')
        return offsets

    def pack(self, sec: int, nanosec: int, values) -> bytes:
        buffer = self.buffer
        for offset in self.stamp_offsets:
            STAMP.pack_into(buffer, offset, sec, nanosec)
        for packer, offset, first, end in self.groups:
            packer.pack_into(buffer, offset, *values[first:end])
        return bytes(buffer)
