"""A small, checkpointable random generator (xoshiro256**) usable from numba and Python.

Why our own: the same generator must drive the compiled episode loop and the one-step interface
used over MAVLink, and its state must be saved in flight checkpoints. The state is a
``uint64[4]`` array that callers own; every draw advances it in place.
"""

from __future__ import annotations

import numpy as np

from sim.jit import njit

_U64 = np.uint64
_MASK53 = np.uint64((1 << 53) - 1)


@njit(inline="always")
def _rotl(x: np.uint64, k: int) -> np.uint64:
    return (x << np.uint64(k)) | (x >> np.uint64(64 - k))


@njit
def next_u64(st: np.ndarray) -> np.uint64:
    """Advance the state and return 64 random bits."""
    s0, s1, s2, s3 = st[0], st[1], st[2], st[3]
    result = _rotl(s1 * np.uint64(5), 7) * np.uint64(9)
    t = s1 << np.uint64(17)
    s2 ^= s0
    s3 ^= s1
    s1 ^= s2
    s0 ^= s3
    s2 ^= t
    s3 = _rotl(s3, 45)
    st[0], st[1], st[2], st[3] = s0, s1, s2, s3
    return result


@njit
def uniform(st: np.ndarray) -> float:
    """A float in [0, 1) with 53 random bits."""
    return float(next_u64(st) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@njit
def randint(st: np.ndarray, n: int) -> int:
    """An integer in [0, n), 1 <= n < 2**32: ``floor(u * n / 2**53)`` for a 53-bit ``u``
    (multiply-shift; bias below 2**-21 relative for n < 2**32).

    The product needs up to 85 bits, so it is formed from 32-bit halves of ``u`` (a plain
    uint64 product overflows once n > 2048); results equal the plain formula where it fits."""
    u = next_u64(st) >> np.uint64(11)
    nn = np.uint64(n)
    hi = (u >> np.uint64(32)) * nn
    lo = (u & np.uint64(0xFFFFFFFF)) * nn
    return int((hi + (lo >> np.uint64(32))) >> np.uint64(21))


def seed_state(seed: int) -> np.ndarray:
    """A fresh generator state from an integer seed (splitmix64 expansion, as the authors of
    xoshiro recommend)."""
    x = int(seed) & 0xFFFFFFFFFFFFFFFF
    out = np.empty(4, dtype=np.uint64)
    for i in range(4):
        x = (x + 0x9E3779B97F4A7C15) & 0xFFFFFFFFFFFFFFFF
        z = x
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & 0xFFFFFFFFFFFFFFFF
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & 0xFFFFFFFFFFFFFFFF
        out[i] = z ^ (z >> 31)
    if not out.any():  # the all-zero state is the one fixed point of xoshiro
        out[0] = 1
    return out


def spawn(seed: int, *keys: int) -> np.ndarray:
    """A generator state for a sub-stream identified by ``keys`` (e.g. environment index), so
    independent parts of a run draw from independent, reproducible streams."""
    h = int(seed) & 0xFFFFFFFFFFFFFFFF
    for k in keys:
        h = (h * 0x100000001B3 ^ (int(k) + 0x9E3779B97F4A7C15)) & 0xFFFFFFFFFFFFFFFF
    return seed_state(h)
