"""Protobuf wire encoding of the per-tick pose message, vectorised.

Building a `foxglove.FrameTransforms` of 25 drones through the protobuf classes costs about
0.1 ms a tick, a tenth of a 25-drone tick's physics; the doubles of every transform have a
fixed layout on the wire, so numpy fills them in one go and only the short per-drone
prefixes (timestamp, frame names) are joined in Python. The bytes decode with the
published schema to the same message the classes would build (tests/test_logs.py).
"""

from __future__ import annotations

from typing import Any, Callable, Sequence

import numpy as np


def varint(value: int) -> bytes:
    if value < 0x80:
        return bytes((value,))
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def length_delimited(field: int, payload: bytes) -> bytes:
    return varint((field << 3) | 2) + varint(len(payload)) + payload


def timestamp(t_ns: int) -> bytes:
    """google.protobuf.Timestamp's body: seconds (1), nanos (2); zeros are left out as proto3 does."""
    seconds, nanos = divmod(int(t_ns), 1_000_000_000)
    return (b"\x08" + varint(seconds) if seconds else b"") + (b"\x10" + varint(nanos) if nanos else b"")


# a FrameTransform's tail: translation (field 4: Vector3 x, y, z) then rotation (field 5:
# Quaternion x, y, z, w), every double behind its one-byte tag
_TAIL = bytes([0x22, 27, 0x09]) + bytes(8) + b"\x11" + bytes(8) + b"\x19" + bytes(8) + \
    bytes([0x2A, 36, 0x09]) + bytes(8) + b"\x11" + bytes(8) + b"\x19" + bytes(8) + b"\x21" + bytes(8)
_TRANSLATION_AT, _ROTATION_AT, _DOUBLE_STRIDE = 3, 32, 9


class _Block:
    """Consecutive transforms whose frame names have one length: an (m, L) byte array whose
    stamp bytes and doubles are strided views, written by one numpy assignment each."""

    def __init__(self, ids: list[bytes], stamp_len: int) -> None:
        body = stamp_len + len(ids[0]) + len(_TAIL)
        head = b"\x0a" + varint(body)
        self.stamp_at = len(head)
        rows = [head + bytes(stamp_len) + ids_i + _TAIL for ids_i in ids]
        self.buffer = np.frombuffer(b"".join(rows), dtype=np.uint8).copy().reshape(len(ids), -1)
        width = self.buffer.shape[1]
        tail = width - len(_TAIL)

        def doubles(at: int, k: int) -> np.ndarray:
            return np.ndarray((len(ids), k), dtype="<f8", buffer=self.buffer, offset=tail + at,
                              strides=(width, _DOUBLE_STRIDE))
        self.translation = doubles(_TRANSLATION_AT, 3)
        self.rotation = doubles(_ROTATION_AT, 4)


class FrameTransformsEncoder:
    """Encodes `foxglove.FrameTransforms`: parent -> child[i] at positions (n, 3), quaternions (n, 4) (w, x, y, z)."""

    def __init__(self, parent: str, children: Sequence[str]) -> None:
        ids = [length_delimited(2, parent.encode()) + length_delimited(3, c.encode()) for c in children]
        self._groups: list[tuple[int, int, list[bytes]]] = []  # [start, stop) drones with ids of one length
        for i, item in enumerate(ids):
            if self._groups and len(self._groups[-1][2][0]) == len(item):
                start, _, group = self._groups[-1]
                group.append(item)
                self._groups[-1] = (start, i + 1, group)
            else:
                self._groups.append((i, i + 1, [item]))
        # the byte layout depends only on the encoded timestamp's length (a few distinct ones)
        self._blocks: dict[int, list[_Block]] = {}

    def encode(self, t_ns: int, positions: np.ndarray, quaternions: np.ndarray) -> bytes:
        stamp = length_delimited(1, timestamp(t_ns))
        blocks = self._blocks.get(len(stamp))
        if blocks is None:
            blocks = self._blocks[len(stamp)] = [_Block(ids, len(stamp)) for _, _, ids in self._groups]
        stamp_bytes = np.frombuffer(stamp, dtype=np.uint8)
        parts = []
        for (start, stop, _), block in zip(self._groups, blocks):
            block.buffer[:, block.stamp_at:block.stamp_at + len(stamp)] = stamp_bytes
            block.translation[:] = positions[start:stop]
            rotation = block.rotation
            rotation[:, 3] = quaternions[start:stop, 0]
            rotation[:, :3] = quaternions[start:stop, 1:]
            parts.append(block.buffer.tobytes())
        return parts[0] if len(parts) == 1 else b"".join(parts)


class DoubleSlots:
    """A serialised message whose chosen double fields are rewritten in place each time.

    `build(values)` must return the message with `values` (k,) as those doubles, each
    somewhere exactly once; it is called once with sentinel values to find where they sit
    on the wire. Every other byte of the message stays as built then.
    """

    def __init__(self, build: "Callable[[np.ndarray], Any]", count: int) -> None:
        sentinels = 3.141592653589793e-200 * (1.0 + np.arange(count) / (2.0 * count))
        data = build(sentinels).SerializeToString()
        offsets = []
        for value in sentinels:
            pattern = np.float64(value).tobytes()
            at = data.find(pattern)
            if at < 0 or data.find(pattern, at + 1) >= 0:
                raise ValueError("a double slot is missing or ambiguous in the template message")
            offsets.append(at)
        self._template = np.frombuffer(data, dtype=np.uint8).copy()
        self._at = np.array(offsets, dtype=np.int64)[:, None] + np.arange(8)
        self.count = count

    def encode(self, values: np.ndarray) -> bytes:
        out = self._template.copy()
        out[self._at] = np.ascontiguousarray(values, dtype="<f8").reshape(-1).view(np.uint8).reshape(-1, 8)
        return out.tobytes()
