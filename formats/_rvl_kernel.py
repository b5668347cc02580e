"""The RVL decoder's loop (:mod:`formats.compressed_depth`), compiled by numba (``cache=True``).

RVL is sequential — each run's length says where the next number is — so it is one pass over
the stream's 4-bit groups; for a 640×480 frame of random depths that is 0.35 s in Python and
4 ms compiled.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def next_number(words: np.ndarray, wi: int, word: int, left: int) -> tuple[int, int, int, int]:
    """The next variable-length number from word ``wi`` on (``left`` of its 4-bit groups unread,
    ``word`` shifted so the next one is on top): ``(value, wi, word, left)``; value -1 where the
    stream ends inside it, -2 for a number longer than 30 bits (no count or delta of a 16-bit
    image is)."""
    value, bits = 0, 0
    while True:
        if left == 0:
            if wi >= words.size:
                return -1, wi, word, left
            word, left, wi = int(words[wi]), 8, wi + 1
        nibble = (word >> 28) & 0xF
        value |= (nibble & 7) << bits
        word, left, bits = (word << 4) & 0xFFFFFFFF, left - 1, bits + 3
        if nibble < 8:
            return value, wi, word, left
        if bits >= 30:
            return -2, wi, word, left


@njit(cache=True, nogil=True)
def rvl_into(words: np.ndarray, out: np.ndarray) -> int:
    """Decode into ``out`` (zeros on entry) as the transport's ``DecompressRVL`` does: a zero-run
    length, a non-zero-run length, that many zigzag deltas, until ``out`` is full. Returns 0, or
    -1 (the stream ends early), -2 (a number too long), -3 (a run past the image), -4 (a pixel
    outside 0–65535)."""
    n, filled, previous = out.size, 0, 0
    wi, word, left = 0, 0, 0
    while filled < n:
        zeros, wi, word, left = next_number(words, wi, word, left)
        if zeros < 0:
            return zeros
        nonzeros, wi, word, left = next_number(words, wi, word, left)
        if nonzeros < 0:
            return nonzeros
        if filled + zeros + nonzeros > n:
            return -3
        filled += zeros
        for _ in range(nonzeros):
            positive, wi, word, left = next_number(words, wi, word, left)
            if positive < 0:
                return positive
            previous += (positive >> 1) ^ -(positive & 1)
            if previous < 0 or previous > 0xFFFF:
                return -4
            out[filled] = previous
            filled += 1
    return 0
