"""Counter-based random numbers for the compiled kernels (numba): each number is a hash of
(seed, instant, run, robot, stream), the splitmix64 finaliser of a counter, so that a run's
numbers do not depend on how runs are spread over threads or grouped in lanes. ``uniform`` in
[0, 1) and, by Marsaglia and Tsang's ziggurat on the same hash, ``normal``.

Examples
--------
>>> 0.0 <= uniform(0, 0, 0, 0, 0) < 1.0
True
"""

from __future__ import annotations

import math

import numpy as np

from . import fused

__all__ = ["uniform", "normal"]

numba = fused.numba
_GOLDEN = 0x9E3779B97F4A7C15

_M64 = (1 << 64) - 1


def _fin_py(z: int) -> int:
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _M64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _M64
    return z ^ (z >> 31)


def _base_py(seed: int, k: int, b: int) -> int:
    z = _fin_py((seed * _GOLDEN + 1) & _M64)
    z = _fin_py((z + k * _GOLDEN) & _M64)
    return _fin_py((z + b * _GOLDEN) & _M64)


def _zig_tables(layers: int = 128):
    """The ziggurat's tables (Marsaglia and Tsang, 2000) for the standard normal."""
    dn = tn = 3.442619855899
    vn = 9.91256303526217e-3
    m1 = 2.0 ** 31
    kn, wn, fn = np.zeros(layers, dtype=np.int64), np.zeros(layers), np.zeros(layers)
    q = vn / math.exp(-0.5 * dn * dn)
    kn[0], kn[1] = int((dn / q) * m1), 0
    wn[0], wn[-1] = q / m1, dn / m1
    fn[0], fn[-1] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(layers - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(vn / dn + math.exp(-0.5 * dn * dn)))
        kn[i + 1] = int((dn / tn) * m1)
        tn = dn
        fn[i] = math.exp(-0.5 * dn * dn)
        wn[i] = dn / m1
    return kn, wn, fn


_KN, _WN, _FN = _zig_tables()
_TAIL = 3.442619855899


def uniform(seed: int, k: int, b: int, i: int, stream: int) -> float:
    """The kernel's uniform number in [0, 1) for (seed, instant, run, robot, stream): the
    splitmix64 finaliser of a counter, so that every robot's draw at every instant is its
    own, whatever thread computes it.

    Examples
    --------
    >>> 0.0 <= uniform(0, 0, 0, 0, 0) < 1.0
    True
    """
    z = _fin_py((_base_py(seed, k, b) + (i * _STREAMS + stream + 1) * _GOLDEN) & _M64)
    return (z >> 11) * 2.0 ** -53


def normal(seed: int, k: int, b: int, i: int, stream: int) -> float:
    """The kernel's standard normal number for (seed, instant, run, robot, stream).

    Examples
    --------
    >>> x = [normal(0, k, 0, 0, 2) for k in range(2000)]
    >>> abs(float(np.mean(x))) < 0.1 and abs(float(np.std(x)) - 1.0) < 0.1
    True
    """
    if not fused.available():
        raise RuntimeError("the kernel's normal numbers need numba")
    base = np.uint64(_base(np.uint64(seed), np.uint64(k), np.uint64(b)))
    return float(_normal(base, np.uint64(i * _STREAMS + stream)))


#: Random numbers one robot may draw per instant (loss of each message, noise).
_STREAMS = 16


if fused.available():  # pragma: no branch
    njit, u64 = numba.njit, numba.uint64

    @njit(inline="always", cache=True, error_model="numpy")
    def _fin(z):
        z = (z ^ (z >> u64(30))) * u64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> u64(27))) * u64(0x94D049BB133111EB)
        return z ^ (z >> u64(31))

    @njit(inline="always", cache=True, error_model="numpy")
    def _base(seed, k, b):
        z = _fin(seed * u64(_GOLDEN) + u64(1))
        z = _fin(z + k * u64(_GOLDEN))
        return _fin(z + b * u64(_GOLDEN))

    @njit(inline="always", cache=True, error_model="numpy")
    def _draw(base, c):
        return _fin(base + (c + u64(1)) * u64(_GOLDEN))

    @njit(inline="always", cache=True, error_model="numpy")
    def _uni(base, c):
        return float(_draw(base, c) >> u64(11)) * (2.0 ** -53)

    @njit(inline="always", cache=True, error_model="numpy")
    def _zig_bits(h):
        """The ziggurat's draw from one hash: a signed 32-bit integer and a layer (0..127)."""
        return np.int64(h >> u64(32)) - np.int64(2147483648), np.int64(h & u64(127))

    @njit(cache=True, error_model="numpy")
    def _zig_slow(base, c, hz, iz):
        """The ziggurat's rare branch: the wedges and the tail."""
        kn, wn, fn = _KN, _WN, _FN
        extra = (c + u64(1)) * u64(0x632BE59BD9B4E019)
        t = u64(0)
        while True:
            x = hz * wn[iz]
            if iz == 0:
                while True:
                    x = -math.log(1.0 - _uni(base ^ extra, t)) / _TAIL
                    y = -math.log(1.0 - _uni(base ^ extra, t + u64(1)))
                    t += u64(2)
                    if y + y >= x * x:
                        break
                return _TAIL + x if hz > 0 else -_TAIL - x
            if fn[iz] + _uni(base ^ extra, t) * (fn[iz - 1] - fn[iz]) < math.exp(-0.5 * x * x):
                return x
            hz, iz = _zig_bits(_draw(base ^ extra, t + u64(1)))
            t += u64(2)
            if abs(hz) < kn[iz]:
                return hz * wn[iz]

    @njit(inline="always", cache=True, error_model="numpy")
    def _normal(base, c):
        """A standard normal number (ziggurat: one hash, a table look-up, a compare; the
        tables are compiled in as constants)."""
        kn, wn = _KN, _WN
        hz, iz = _zig_bits(_draw(base, c))
        v = hz * wn[iz]
        if not abs(hz) < kn[iz]:
            v = _zig_slow(base, c, hz, iz)
        return v

    @njit(cache=True, error_model="numpy")
    def _uniform_rows(bases, n, c_off, out, j):
        """``out[j, i, w]``: the uniform number of stream ``c_off`` of robot ``i`` of lane
        ``w`` (every robot's draw, whether or not it is used: the numbers are functions of
        the counter, so drawing more changes none)."""
        for i in range(n):
            c = u64(i * _STREAMS + c_off)
            for w in range(out.shape[2]):
                out[j, i, w] = _uni(bases[w], c)

    @njit(cache=True, error_model="numpy")
    def _normal_rows(bases, n, c_off, out, j, slow):
        """``out[j, i, w]``: ``_normal`` of stream ``c_off`` of robot ``i`` of lane ``w``:
        the ziggurat's common case for the whole row first (no branch), then its rare
        branch where it is needed."""
        kn, wn = _KN, _WN
        for i in range(n):
            c = u64(i * _STREAMS + c_off)
            for w in range(out.shape[2]):
                hz, iz = _zig_bits(_draw(bases[w], c))
                out[j, i, w] = hz * wn[iz]
                slow[i, w] = not abs(hz) < kn[iz]
        for i in range(n):
            for w in range(out.shape[2]):
                if slow[i, w]:
                    c = u64(i * _STREAMS + c_off)
                    hz, iz = _zig_bits(_draw(bases[w], c))
                    out[j, i, w] = _zig_slow(bases[w], c, hz, iz)
