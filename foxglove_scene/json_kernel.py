"""JSON templates with integer holes filled a block of messages at a time (numba): the bytes ``template % ints``
gives, for templates whose only placeholders are ``%d`` (and ``%%``).

The 3D channels' FrameTransforms are such templates (frames.py: integer millionths and the stamp's seconds and
nanoseconds); for the offline replay's writer, Python's ``%`` over a UR5 trio's 18 transforms (162 integers) and
the string's encoding were the largest item of the robots' channel after its forward kinematics. Here a block's
messages are written into one byte buffer by one compiled call; tests/test_foxglove_batch.py holds them equal to
the ``%`` formatting's bytes.
"""

from __future__ import annotations

import re

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

_HOLE = re.compile(r"%(.)", re.DOTALL)
_MAX_DIGITS = 20  # an int64's sign and 19 digits


@nb.njit(cache=True)
def fill(static: np.ndarray, bounds: np.ndarray, ints: np.ndarray, out: np.ndarray, ends: np.ndarray) -> int:
    """Row r of ``ints`` (n, H) into the template whose static bytes are ``static[bounds[j]:bounds[j + 1]]``
    before hole j (j = 0..H, the last one after the last hole): the rows one after another into ``out`` (sized
    for the longest numbers), row r ending at ``ends[r]``. Returns the bytes written."""
    digits = np.empty(_MAX_DIGITS, dtype=np.uint8)
    p = 0
    holes = ints.shape[1]
    for r in range(ints.shape[0]):
        for j in range(holes + 1):
            for b in range(bounds[j], bounds[j + 1]):
                out[p] = static[b]
                p += 1
            if j == holes:
                break
            v = ints[r, j]
            if v < 0:
                out[p] = 45  # '-'
                p += 1
                u = np.uint64(-(v + 1)) + np.uint64(1)  # the magnitude, int64's minimum included
            else:
                u = np.uint64(v)
            d = 0
            while True:
                digits[d] = 48 + np.uint8(u % np.uint64(10))
                u //= np.uint64(10)
                d += 1
                if u == 0:
                    break
            while d > 0:
                d -= 1
                out[p] = digits[d]
                p += 1
        ends[r] = p
    return p


class IntTemplate:
    """A ``%``-template of ``%d`` holes (``%%`` a literal percent sign), filled by :meth:`fill_many`."""

    def __init__(self, template: str):
        pieces: list[str] = []
        text, at = [], 0
        for m in _HOLE.finditer(template):
            text.append(template[at : m.start()])
            at = m.end()
            if m.group(1) == "%":
                text.append("%")
            elif m.group(1) == "d":
                pieces.append("".join(text))
                text = []
            else:
                raise ValueError(f"template placeholder %{m.group(1)}: only %d and %% are filled here")
        text.append(template[at:])
        pieces.append("".join(text))
        encoded = [p.encode() for p in pieces]
        self.holes = len(encoded) - 1
        self._static = np.frombuffer(b"".join(encoded), dtype=np.uint8).copy()
        self._bounds = np.cumsum([0] + [len(e) for e in encoded]).astype(np.int64)

    def fill_many(self, ints: np.ndarray) -> list[bytes]:
        """``(template % tuple(row)).encode()`` of each row of ``ints`` (n, holes), int64."""
        ints = np.ascontiguousarray(ints, dtype=np.int64)
        n = len(ints)
        if ints.shape != (n, self.holes):
            raise ValueError(f"{ints.shape} integers for a template of {self.holes} holes a row")
        out = np.empty(n * (len(self._static) + _MAX_DIGITS * self.holes), dtype=np.uint8)
        ends = np.empty(n, dtype=np.int64)
        data = out[: fill(self._static, self._bounds, ints, out, ends)].tobytes()
        starts = [0] + ends[:-1].tolist()
        return [data[a:b] for a, b in zip(starts, ends.tolist())]


def load() -> None:
    """Compile the kernel (or load it from numba's cache) now: see frame_kernel.load."""
    IntTemplate("%d").fill_many(np.zeros((1, 1), dtype=np.int64))
