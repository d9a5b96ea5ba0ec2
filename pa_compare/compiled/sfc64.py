"""numpy's ``Generator(SFC64).standard_normal``, compiled inline: the same numbers, drawn in place.

numba can take a ``numpy.random.Generator`` into compiled code, but it calls the bit generator through
a function pointer for every number (so the calls do not inline) and unboxing a generator costs some
10 us per call. Here the 256-bit SFC64 state is read and written directly (``sfc64_state``: a
``(4,)`` ``uint64`` view of the generator's own state, so the generator sees every draw), and the
ziggurat of numpy's ``random_standard_normal`` (``numpy/random/src/distributions/distributions.c``,
the version numba's ``numba/np/random/distributions.py`` mirrors) runs on it with the same constants
and the same arithmetic. ``tests/compiled/test_sfc64.py`` checks the numbers and the generator's state
afterwards against numpy's own draws, including the ziggurat's rare tail and wedge branches.
"""

from __future__ import annotations

import ctypes

import numba
import numpy as np
from numba.np.random._constants import fi_double, ki_double, wi_double, ziggurat_nor_inv_r, ziggurat_nor_r

_WI = np.asarray(wi_double, dtype=np.float64)
_KI = np.asarray(ki_double, dtype=np.uint64)
_FI = np.asarray(fi_double, dtype=np.float64)
_WI.flags.writeable = _KI.flags.writeable = _FI.flags.writeable = False


def sfc64_state(generator: np.random.Generator) -> np.ndarray:
    """``(4,)`` ``uint64`` view of the SFC64 state words of ``generator`` (writing it moves the generator).

    The view aliases the bit generator's memory: keep ``generator`` alive while it is used.
    """
    bit_generator = generator.bit_generator
    if not isinstance(bit_generator, np.random.SFC64):
        raise TypeError(f"generator: expected an SFC64 bit generator, got {type(bit_generator).__name__}")
    # numpy's sfc64_state struct starts with ``uint64_t s[4]`` (then the next_uint32 buffer, unused here).
    words = (ctypes.c_uint64 * 4).from_address(bit_generator.ctypes.state_address)
    view = np.ctypeslib.as_array(words)
    view.setflags(write=True)
    return view


@numba.njit(cache=True, inline="always")
def _rotl(value, rot):
    return (value << np.uint64(rot)) | (value >> np.uint64(64 - rot))


@numba.njit(cache=True, inline="always")
def _next_uint64(s0, s1, s2, s3):
    """SFC64's ``sfc64_next`` (``numpy/random/src/sfc64/sfc64.h``) on the state words in registers:
    returns ``(number, s0, s1, s2, s3)``, the words after the step."""
    tmp = s0 + s1 + s3
    return tmp, s1 ^ (s1 >> np.uint64(11)), s2 + (s2 << np.uint64(3)), _rotl(s2, 24) + tmp, s3 + np.uint64(1)


@numba.njit(cache=True, inline="always")
def _next_double(s0, s1, s2, s3):
    r, s0, s1, s2, s3 = _next_uint64(s0, s1, s2, s3)
    return np.float64(np.int64(r >> np.uint64(11))) * (1.0 / 9007199254740992.0), s0, s1, s2, s3


@numba.njit(cache=True, inline="always")
def _ziggurat_candidate(r):
    """numpy's split of one 64-bit draw: the layer ``idx``, ``rabs`` and the candidate ``x``."""
    idx = np.int64(r & np.uint64(0xFF))
    r = r >> np.uint64(8)
    rabs = (r >> np.uint64(1)) & np.uint64(0x000FFFFFFFFFFFFF)
    x = np.float64(np.int64(rabs)) * _WI[idx]  # rabs < 2^52: exact, and a plain signed conversion
    if r & np.uint64(1):
        x = -x
    return idx, rabs, x


@numba.njit(cache=True)
def _standard_normal_slow(s0, s1, s2, s3, idx, rabs, x):
    """The ziggurat's rare branches (about 0.7% of the draws): the tail (``idx == 0``) and the wedges.
    Returns ``(x, s0, s1, s2, s3)``."""
    while True:
        if idx == 0:
            while True:
                u, s0, s1, s2, s3 = _next_double(s0, s1, s2, s3)
                xx = -ziggurat_nor_inv_r * np.log1p(-u)
                u, s0, s1, s2, s3 = _next_double(s0, s1, s2, s3)
                yy = -np.log1p(-u)
                if yy + yy > xx * xx:
                    if (rabs >> np.uint64(8)) & np.uint64(1):
                        return -(ziggurat_nor_r + xx), s0, s1, s2, s3
                    return ziggurat_nor_r + xx, s0, s1, s2, s3
        u, s0, s1, s2, s3 = _next_double(s0, s1, s2, s3)
        if (_FI[idx - 1] - _FI[idx]) * u + _FI[idx] < np.exp(-0.5 * x * x):
            return x, s0, s1, s2, s3
        # Rejected: a fresh draw, as numpy's loop.
        r, s0, s1, s2, s3 = _next_uint64(s0, s1, s2, s3)
        idx, rabs, x = _ziggurat_candidate(r)
        if rabs < _KI[idx]:
            return x, s0, s1, s2, s3


@numba.njit(cache=True, error_model="numpy")
def sfc64_standard_normals(s, out):
    """Fill ``out`` (1-D, float64) with the standard normals ``Generator(SFC64).standard_normal(out=out)``
    would draw from the state words ``s`` ``(4,)`` (``sfc64_state``), advancing ``s`` the same way."""
    s0, s1, s2, s3 = s[0], s[1], s[2], s[3]
    for i in range(out.shape[0]):
        r, s0, s1, s2, s3 = _next_uint64(s0, s1, s2, s3)
        idx, rabs, x = _ziggurat_candidate(r)
        if rabs >= _KI[idx]:
            x, s0, s1, s2, s3 = _standard_normal_slow(s0, s1, s2, s3, idx, rabs, x)
        out[i] = x
    s[0], s[1], s[2], s[3] = s0, s1, s2, s3
