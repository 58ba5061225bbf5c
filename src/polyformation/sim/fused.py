"""Fused kernels (numba, optional extra ``compiled``): the same laws, compiled, blocked in time.

The per-robot laws of ``laws`` are compiled as they are (``numba.njit(laws.midpoint_law)``,
...) and called robot by robot, so the kernels cannot drift from the reference NumPy engine:
they run the same arithmetic in the same order, and the tests check equality (in practice the
results are bitwise equal).

Every law reads only a robot's own state and its two ring neighbours', and the two coordinates
of the plane never mix. So the kernels step a stretch of the ring (a long ring's stretches one
coordinate at a time) many steps at a time, inside the CPU's fastest cache (temporal
blocking):

- **Small rings** (``n <= PERIODIC_MAX``, e.g. a batch of 1000 rings of 120 robots) are
  stepped whole for all the steps of a call, several rings interleaved in one buffer per
  thread (``batch_group``; robot ``i`` of each ring side by side), both coordinates; the
  vertex errors, speeds and measured ratios are made there, from the buffer. A special robot
  or a ring's wrap-around is then one row of adjacent numbers, like the sweep itself.
- **Long rings** are cut into chunks of about ``CHUNK_ROBOTS`` robots. A chunk is copied into
  a small local buffer together with ``BLOCK_STEPS`` robots on either side (its halo), stepped
  ``BLOCK_STEPS`` times (the valid stretch shrinks by one robot on each side per step), and
  its own robots written back. The halos are taken before any chunk writes, so the state is
  updated in place: no second copy of the ring. Their kernels are in ``sim.fused_long``; the
  per-robot pieces both kinds share (the compiled laws, a stretch's sweep, the special
  robots' fix-up, the records) in ``sim.fused_core``.

Robots with another law than the midpoint law (vertex robots, the anchor, an estimator's
predecessor) are listed per chunk and fixed up after each step's sweep, as the reference does.
In a long ring the robots a phase watches (the vertex robots, or the estimators' predecessors)
are recorded at every step, so vertex errors, speeds and measured ratios are exact per step.

The kernels only move robots. The stopping rule and the phase switch stay in ``engine``, which
calls the kernels in chunks of steps; for small rings whose history is not kept, the
estimation's stopping rule runs in ``fused_rule.ruled_estimation_steps``, a kernel that
steps as ``_whole`` does (``_load``, ``_sweep``, ``_store``) with the rule after each step.

Examples
--------
>>> available() in (True, False)
True
"""

from __future__ import annotations

import numpy as np

from .fused_core import KIND_EXCITED, KIND_HOLD, KIND_VERTEX

__all__ = ["available", "estimation_steps", "formation_steps", "to_soa", "from_soa", "layout",
           "batch_group", "records_needed"]

try:  # pragma: no cover - depends on the environment
    import numba

    _HAVE_NUMBA = True
except ImportError:  # pragma: no cover
    numba = None
    _HAVE_NUMBA = False

#: Rings up to this size are stepped whole (no halos).
PERIODIC_MAX = 2048
#: Robots per chunk of a long ring, one coordinate at a time: five buffers of
#: ``CHUNK_ROBOTS + 2 BLOCK_STEPS`` floats (40 KiB) stay in a 48 KiB L1 data cache.
CHUNK_ROBOTS = 896
#: Steps per block of a long ring (the halo on each side of a chunk).
BLOCK_STEPS = 64
#: The same when both coordinates share a chunk (needed for each step's largest speed).
JOINT_CHUNK_ROBOTS, JOINT_BLOCK_STEPS = 448, 32


def available() -> bool:
    """Whether numba is installed (``pip install 'polyformation[compiled]'``).

    Examples
    --------
    >>> isinstance(available(), bool)
    True
    """
    return _HAVE_NUMBA


def layout(n: int, joint: bool = False, block=None) -> tuple[int, int]:
    """How a ring of ``n`` robots is stepped: ``(chunks, block_steps)``; one chunk means the
    whole ring at once (no halos). ``joint``: both coordinates in one chunk. ``block``:
    ``(chunk_robots, block_steps)`` instead of the defaults (tests use small ones).

    Examples
    --------
    >>> layout(120)
    (1, 0)
    >>> layout(1_000_000)
    (1117, 64)
    """
    if block is None:
        if n <= PERIODIC_MAX:
            return 1, 0
        block = (JOINT_CHUNK_ROBOTS, JOINT_BLOCK_STEPS) if joint else (CHUNK_ROBOTS,
                                                                      BLOCK_STEPS)
    size, steps = int(block[0]), int(block[1])
    chunks = -(-n // size)
    if chunks < 3 or n // chunks < steps or steps < 1:
        raise ValueError(f"a ring of {n} robots cannot be blocked as {block}: it needs at "
                         "least 3 chunks of at least block_steps robots")
    return chunks, steps


def batch_group(n: int, B: int) -> int:
    """How many small rings of a batch one thread steps together: as many as keep both
    coordinates' five buffers within 40 KiB (the L1 data cache is 48 KiB); at most ``B``.

    Examples
    --------
    >>> batch_group(120, 1000), batch_group(1000, 1000), batch_group(120, 3)
    (4, 1, 3)
    """
    return int(max(1, min(B, 512 // max(n, 1))))


if _HAVE_NUMBA:  # pragma: no branch
    from .fused_core import _errors, _heard, _ratio_row, mid, move, ver
    from .fused_long import _blocks, _gather, _ratios, _speeds, _tables, _vertex_errors

    njit, prange, uint64 = numba.njit, numba.prange, numba.uint64

    @njit(parallel=True, cache=True)
    def _whole(q, v, vo, sigma, alpha, dt, steps, loc, ent, kind, idx, par, exc, probe, G,
               mode, r_star, virt, tolerance, err, vsp, ms, need_ms, last_bad, ratio):
        """Small rings: ``G`` rings of a batch interleaved in one buffer per thread
        (``_load``), both coordinates, stepped whole for ``steps`` steps (``_sweep``). The
        outputs are made here, from the buffer, after each step:

        - ``mode`` 1 (formation), probes the vertex robots: the vertex errors against
          ``r_star`` and the vertex speeds (``err``, ``vsp``: every step's if they have a row
          per step, else the last step's), each run's last step with a vertex error not below
          ``tolerance`` (``last_bad``), and the largest squared speed where ``need_ms`` asks
          (``ms``, rows as ``err``);
        - ``mode`` 2 (estimation), probes the estimators' predecessors: the ratio of their
          speed to the virtual robot's (``virt``) per step (``ratio``).
        """
        B, n = q.shape[0], q.shape[2]
        every = err.shape[0] == steps
        for g in prange((B + G - 1) // G):
            b0 = g * G
            W = min(G, B - b0)
            buf = np.empty((2, 5, W * n))
            _load(buf, q, v, vo, b0, W, n)
            iq, iv, iw, iqn, ivn = 0, 1, 2, 3, 4
            for k in range(steps):
                _sweep(buf, iq, iv, iw, iqn, ivn, W, n, sigma, alpha, dt, loc, ent, kind, idx,
                       par, exc, k, b0)
                iq, iv, iw, iqn, ivn = iqn, ivn, iv, iq, iw
                qx, qy, vx, vy = buf[0, iq], buf[1, iq], buf[0, iv], buf[1, iv]
                for r in range(W):
                    b = b0 + r
                    if mode == 1:
                        if _errors(qx, qy, vx, vy, r, W, probe, r_star, tolerance, err, vsp,
                                   k if every else 0, b, every or k == steps - 1):
                            last_bad[b] = k
                        if need_ms[k]:
                            best = 0.0
                            for i in range(r, W * n, W):
                                s2 = vx[i] * vx[i] + vy[i] * vy[i]
                                if s2 > best:
                                    best = s2
                            ms[k if every else 0, b, 0] = best
                    else:
                        _ratio_row(vx, vy, r, W, probe, virt, ratio, k, b)
            _store(buf, q, v, vo, b0, W, n, iq, iv, iw)

    @njit(inline="always", cache=True)
    def _load(buf, q, v, vo, b0, W, n):
        """Runs ``b0 .. b0 + W - 1`` into a thread's buffer, interleaved: robot ``i`` of the
        ``r``-th run at ``i * W + r``, both coordinates."""
        for d in range(2):
            for r in range(W):
                for i in range(n):
                    buf[d, 0, i * W + r] = q[b0 + r, d, i]
                    buf[d, 1, i * W + r] = v[b0 + r, d, i]
                    buf[d, 2, i * W + r] = vo[b0 + r, d, i]

    @njit(inline="always", cache=True)
    def _store(buf, q, v, vo, b0, W, n, iq, iv, iw):
        """``_load`` backwards: the buffer's current positions and velocities to the state."""
        for d in range(2):
            for r in range(W):
                for i in range(n):
                    q[b0 + r, d, i] = buf[d, iq, i * W + r]
                    v[b0 + r, d, i] = buf[d, iv, i * W + r]
                    vo[b0 + r, d, i] = buf[d, iw, i * W + r]

    @njit(inline="always", cache=True)
    def _line_w(buf, d, iq, iv, i_s, iqn, ivn, lo, hi, w, alpha, dt):
        """``_line`` for coordinate ``d`` of the interleaved buffer of ``_load`` (slots
        ``iq``, ``iv`` the positions and velocities, ``i_s`` the neighbours' velocities, the
        new ones to ``iqn``, ``ivn``): a robot's neighbours are ``w`` places away. The buffer
        is indexed whole, not through views of its rows: each view costs two atomic reference
        counts, which for a batch's rings are a good part of a step."""
        ww = uint64(w)
        for i in range(uint64(lo), uint64(hi)):
            buf[d, ivn, i] = mid(buf[d, iq, i], buf[d, iq, i - ww], buf[d, iq, i + ww],
                                 buf[d, i_s, i - ww], buf[d, i_s, i + ww], alpha)
            buf[d, iqn, i] = move(buf[d, iq, i], buf[d, iv, i], dt)

    @njit(inline="always", cache=True)
    def _sweep(buf, iq, iv, iw, iqn, ivn, W, n, sigma, alpha, dt, loc, ent, kind, idx, par,
               exc, k, b0):
        """One step of ``W`` rings of ``n`` robots interleaved in ``buf`` (``_load``; both
        coordinates; slots ``iq``, ``iv``, ``iw`` the positions, velocities and previous
        velocities, the new ones to ``iqn``, ``ivn``): one sweep of the midpoint law over all
        of them, then the rows of robots ``0`` and ``n - 1`` (the wrap-around) and of the
        special robots (``_fix_rows``). Each row is the same robot of ``W`` runs, so every
        fix-up is a loop over adjacent numbers too."""
        N = W * n
        L = (n - 1) * W
        nx = (1 % n) * W
        i_s = iv if sigma == 1 else iw
        for d in range(2):
            _line_w(buf, d, iq, iv, i_s, iqn, ivn, W, N - W, W, alpha, dt)
            for r in range(W):
                buf[d, ivn, r] = mid(buf[d, iq, r], buf[d, iq, L + r], buf[d, iq, nx + r],
                                     buf[d, i_s, L + r], buf[d, i_s, nx + r], alpha)
                buf[d, iqn, r] = move(buf[d, iq, r], buf[d, iv, r], dt)
            if n > 1:
                for z in range(L, L + W):
                    buf[d, ivn, z] = mid(buf[d, iq, z], buf[d, iq, z - W], buf[d, iq, z - L],
                                         buf[d, i_s, z - W], buf[d, i_s, z - L], alpha)
                    buf[d, iqn, z] = move(buf[d, iq, z], buf[d, iv, z], dt)
            _fix_rows(buf, d, iq, i_s, ivn, W, n, loc, ent, kind, idx, par, exc, k, b0, alpha,
                      sigma)

    @njit(inline="always", cache=True)
    def _fix_rows(buf, d, iq, i_s, ivn, W, n, loc, ent, kind, idx, par, exc, k, b0, alpha,
                  sigma):
        """``_fix`` for coordinate ``d`` of the interleaved buffer: special robot ``x``
        (robot ``loc[x]`` of every run) is the row ``loc[x] * W .. loc[x] * W + W - 1``."""
        for x in range(loc.shape[0]):
            r0 = loc[x]
            e = ent[x]
            o = r0 * W
            op = (r0 - 1 if r0 > 0 else n - 1) * W
            on = (r0 + 1 if r0 + 1 < n else 0) * W
            kd = kind[e]
            j = idx[e]
            if kd == KIND_VERTEX:
                for w in range(W):
                    buf[d, ivn, o + w] = ver(buf[d, iq, o + w], buf[d, iq, op + w],
                                             buf[d, i_s, op + w], par[d, j], alpha)
            elif kd == KIND_HOLD:
                for w in range(W):
                    buf[d, ivn, o + w] = 0.0
            else:
                for w in range(W):
                    buf[d, ivn, o + w] = mid(buf[d, iq, o + w], buf[d, iq, op + w],
                                             buf[d, iq, on + w], buf[d, i_s, op + w],
                                             _heard(exc, sigma, k, b0 + w, d, j), alpha)

def _need():
    if not _HAVE_NUMBA:  # pragma: no cover
        raise ImportError("the fused engine needs numba: pip install 'polyformation[compiled]'")


def _advance(st, special, kind, idx, par, exc, probe, steps, alpha, dt, sigma, need_ms,
             block, group, mode, out):
    """Step the SoA state ``st`` (``q``, ``v``, ``vo``: ``(B, 2, n)``, updated in place)
    ``steps`` times. A small ring fills ``out`` itself (see ``_whole``) and returns
    ``None``. A long ring returns the probes' records ``(B, 4, steps, P)`` (x, y, vx, vy
    after each step), and, where ``need_ms`` asks for more than the last step and so both
    coordinates share a chunk, fills ``out["ms"]`` with each run's largest squared speed
    per chunk."""
    _need()
    q, v, vo = st["q"], st["v"], st["vo"]
    B, n = q.shape[0], q.shape[2]
    joint = bool(need_ms[:-1].any())  # the last step's is taken from the state afterwards
    H, T = layout(n, joint, block)
    if H == 1:
        ent = np.arange(special.shape[0], dtype=np.int64)
        _whole(q, v, vo, sigma, alpha, dt, steps, special, ent, kind, idx, par, exc, probe,
               batch_group(n, B) if group is None else group, mode, out["r_star"],
               out["virt"], out["tolerance"], out["err"], out["vs"], out["ms"], need_ms,
               out["bad"], out["ratio"])
        return None
    rec = np.empty((B, 4, steps, probe.shape[0]))
    out["ms"] = np.zeros((steps, B, H)) if joint else None
    done, tables, Tt = 0, None, -1
    while done < steps:
        Tb = min(T, steps - done)
        if Tb != Tt:
            tables, Tt = _tables(n, H, Tb, special, probe), Tb
            halo = np.empty((B * H, 2, 3, 2, Tb))
        _gather(q, v, vo, halo, H, Tb)
        _blocks(q, v, vo, halo, H, Tb, done, sigma, alpha, dt, tables, kind, idx, par, exc,
                rec, out["ms"] if joint else _NO_MS, need_ms, joint)
        done += Tb
    return rec


def records_needed(n: int) -> bool:
    """Whether the kernels record the probes of a ring of ``n`` robots at every step (4
    numbers per chain, run and step; long rings), rather than making the outputs in place
    (small rings). The engine sizes its calls by it.

    Examples
    --------
    >>> records_needed(120), records_needed(1_000_000)
    (False, True)
    """
    return layout(n)[0] > 1


def _largest_speeds(st, ms_part, need_ms, rows):
    """The largest speed of each run ``(rows, B)``: every step's (NaN where not asked) if
    ``rows`` is the number of steps, else the last step's; from the squared speeds per chunk
    ``ms_part`` ``(rows, B, chunks)``, or, if there are none, from the state."""
    B = st["q"].shape[0]
    out = np.full((rows, B), np.nan)
    if ms_part is not None:
        asked = np.flatnonzero(need_ms) if rows == need_ms.shape[0] else [0]
        out[asked] = np.sqrt(ms_part[asked].max(axis=-1))
    else:
        n = st["v"].shape[2]
        _speeds(st["v"], out[-1], max(1, min(n // 8192, 64)) if B < 4 else 1)
    return out


_NO_EXC = np.zeros((2, 1, 2, 1))
_NO_MS = np.zeros((1, 1, 1))


def to_soa(x: np.ndarray) -> np.ndarray:
    """Swap the last two axes into a contiguous copy: ``(B, n, 2)`` to the kernels' layout
    ``(B, 2, n)``; the same call (``from_soa``) goes back.

    Examples
    --------
    >>> to_soa(np.zeros((1, 5, 2))).shape
    (1, 2, 5)
    >>> from_soa(np.zeros((1, 2, 5))).shape
    (1, 5, 2)
    """
    return np.ascontiguousarray(np.swapaxes(x, -1, -2))


from_soa = to_soa


def _i64(x):
    return np.ascontiguousarray(x, dtype=np.int64)


def estimation_steps(state: dict, consts: dict, steps: int, block=None,
                     group=None) -> np.ndarray:
    """Advance the estimation state (SoA arrays, in place) ``steps`` steps; returns the
    measured ratios ``(steps, B, m)`` of instants ``k0 + 1 .. k0 + steps`` (``k0`` the state's
    instant).

    Every vertex robot holds still; the predecessor of the estimator of chain ``j``
    (``vidx[j]``) hears the virtual velocity ``virt`` (sigma = 1) or the previous one
    ``old_virt`` (sigma = 2) instead of its successor's, which alternates each step.

    Examples
    --------
    A ring of 4 robots with vertex robots 0 and 3: the estimator's predecessor first answers
    with half the excitation (the midpoint law averages its neighbours' velocities).

    >>> z = np.zeros((1, 2, 4))
    >>> st = {"q": z.copy(), "v": z.copy(), "vo": z.copy(),
    ...       "virt": np.array([[[1.0, 1.0], [0.0, 0.0]]]), "old_virt": np.zeros((1, 2, 2))}
    >>> c = {"vidx": np.array([3, 0]), "pred_idx": np.array([2, 3]),
    ...      "pred_pred": np.array([1, 2]), "alpha": 0.5, "dt": 0.01, "sigma": 1}
    >>> estimation_steps(st, c, 2)[:, 0, 0].tolist()
    [0.5, 0.5]
    """
    special, kind, idx, exc = estimation_specials(state, consts)
    virt0, pred = state["virt"], _i64(consts["pred_idx"])
    ratio = np.empty((steps, state["q"].shape[0], pred.size))
    out = {"r_star": np.zeros((1, 2)), "virt": virt0, "tolerance": 0.0,
           "err": np.empty((1, 1, 1)), "vs": np.empty((1, 1, 1)), "ms": np.zeros((1, 1, 1)),
           "bad": np.empty(1, np.int64), "ratio": ratio}
    rec = _advance(state, special, kind, idx, np.zeros((2, 1)), exc, pred, steps,
                   float(consts["alpha"]),
                   float(consts["dt"]), int(consts["sigma"]), np.zeros(steps, dtype=np.bool_),
                   block, group, 2, out)
    if rec is not None:
        _ratios(rec, virt0, ratio)
    alternate(state, steps)
    return ratio


def estimation_specials(state: dict, consts: dict):
    """The estimation phase's special robots for the kernels: their indices, kinds (the
    estimators' predecessors hear the excitation, the vertex robots hold still), their
    chains, and the excitation at the call's first instant and the one before it."""
    vidx, pred = _i64(consts["vidx"]), _i64(consts["pred_idx"])
    n = state["q"].shape[2]
    vertex = np.zeros(n, dtype=bool)
    vertex[vidx] = True
    excited = np.flatnonzero(~vertex[pred] & (pred != vidx))
    special = np.concatenate([pred[excited], vidx])
    kind = np.concatenate([np.full(excited.size, KIND_EXCITED), np.full(vidx.size, KIND_HOLD)])
    idx = np.concatenate([excited, np.zeros(vidx.size, np.int64)])
    exc = np.ascontiguousarray(np.stack([state["virt"], state["old_virt"]]))
    return _i64(special), _i64(kind), _i64(idx), exc


def alternate(state: dict, steps: int) -> None:
    """The virtual velocities after ``steps`` more steps: they alternate, so after an even
    number of steps they are back (exactly: negation is exact)."""
    virt0 = state["virt"]
    last, before = (virt0, -virt0) if steps % 2 == 0 else (-virt0, virt0)
    state["virt"], state["old_virt"] = np.ascontiguousarray(last), np.ascontiguousarray(before)


def formation_steps(state: dict, consts: dict, steps: int, every_step: bool = True,
                    block=None, group=None, tolerance: float = 0.0):
    """Advance the formation state (SoA arrays, in place) ``steps`` steps; returns vertex
    errors, vertex speeds ``(rows, B, m)``, the largest speed ``(rows, B)`` and, per run, the
    last of these steps (0-based, -1 if none) at which a vertex error was not below
    ``tolerance``. With ``every_step`` the rows are instants ``k0 + 1 .. k0 + steps``, else
    only the last of them.

    Examples
    --------
    Three robots, all vertex robots, already on the triangle: nothing moves.

    >>> q = np.array([[[0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    >>> z = np.zeros_like(q)
    >>> st = {"q": q.copy(), "v": z.copy(), "vo": z.copy()}
    >>> r_star = np.array([[-1.0, 0.0], [1.0, -1.0], [0.0, 1.0]])
    >>> c = {"s_idx": np.array([0, 1, 2]), "movers": np.array([1, 2]), "anchor": 0,
    ...      "lstar": np.ascontiguousarray(r_star[:2].T), "r_star": r_star, "alpha": 0.5,
    ...      "dt": 0.1, "sigma": 1}
    >>> err, vs, ms, bad = formation_steps(st, c, 3, tolerance=1e-9)
    >>> err.shape, float(err.max()), float(ms.max()), bad.tolist()
    ((3, 1, 3), 0.0, 0.0, [-1])
    """
    movers = _i64(consts["movers"])
    special = np.concatenate([movers, [int(consts["anchor"])]])
    kind = np.concatenate([np.full(movers.size, KIND_VERTEX), [KIND_HOLD]])
    idx = np.concatenate([np.arange(movers.size), [0]])
    need = np.zeros(steps, dtype=np.bool_)
    need[:] = every_step
    need[-1] = True
    par = np.ascontiguousarray(consts["lstar"], dtype=float).reshape(2, -1)
    if par.shape[1] == 0:
        par = np.zeros((2, 1))
    B = state["q"].shape[0]
    m = consts["s_idx"].shape[0]
    rows = steps if every_step else 1
    r_star = np.ascontiguousarray(consts["r_star"], dtype=float)
    out = {"r_star": r_star, "virt": np.ones((1, 2, 1)), "tolerance": float(tolerance),
           "err": np.empty((rows, B, m)), "vs": np.empty((rows, B, m)),
           "ms": np.zeros((rows, B, 1)), "bad": np.full(B, -1, np.int64),
           "ratio": np.empty((1, 1, 1))}
    rec = _advance(state, _i64(special), _i64(kind), _i64(idx), par, _NO_EXC,
                   _i64(consts["s_idx"]), steps, float(consts["alpha"]), float(consts["dt"]),
                   int(consts["sigma"]), need, block, group, 1, out)
    if rec is not None:
        _vertex_errors(rec, r_star, out["err"], out["vs"], float(tolerance), out["bad"])
        del rec
    ms = _largest_speeds(state, out["ms"], need, rows)
    return out["err"], out["vs"], ms, out["bad"]
