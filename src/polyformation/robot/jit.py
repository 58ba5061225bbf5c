"""Compiling the plain functions of numbers that every executor shares (numba, optional
extra ``compiled``): a formation law's two functions as first-class functions
(``law_functions``, numba ``cfunc``s, so that one compiled executor takes any law without
being compiled again) and a robot's steps, inlined where a compiled executor calls them
(``compile_step``). A function that calls other plain functions by name has them compiled
with it. The NumPy executors call the same functions as they are.

Examples
--------
>>> from polyformation.robot.event_steps import level_one
>>> compile_step(level_one)(True, True, False)  # doctest: +SKIP
True
"""

from __future__ import annotations

import math
import types

try:  # pragma: no cover - numba is an extra
    import numba
except ImportError:  # pragma: no cover
    numba = None

__all__ = ["law_functions", "place_function", "compile_step", "NON_VERTEX_SIG", "VERTEX_SIG",
           "PLACE_SIG"]

#: The numba signatures of a formation law's two functions, one coordinate at a time
#: (``model.formation_laws``): non-vertex ``(q, q_prev, q_next, v, v_prev, v_next, dt, gain,
#: beta)`` and vertex ``(q, q_prev, v, v_prev, l_star, dt, gain, beta)``.
NON_VERTEX_SIG = "float64(" + ", ".join(["float64"] * 9) + ")"
VERTEX_SIG = "float64(" + ", ".join(["float64"] * 8) + ")"
#: The signature of a law's place function (``FormationLaw.cascade``, a law that passes places
#: on): ``(q, q_prev, v, f_prev, step, dt)``, one coordinate at a time.
PLACE_SIG = "float64(" + ", ".join(["float64"] * 6) + ")"
_CFUNCS: dict = {}


def _with_jitted_globals(fn, memo: dict):
    """``fn`` with every plain function it calls by name replaced by its numba-compiled form
    (so that a law written once, calling other laws, compiles as it is)."""
    if fn in memo:
        return memo[fn]
    g = dict(fn.__globals__)
    for name in fn.__code__.co_names:
        obj = g.get(name)
        if isinstance(obj, types.FunctionType):
            g[name] = numba.njit(_with_jitted_globals(obj, memo), cache=_cacheable(obj))
    new = types.FunctionType(fn.__code__, g, fn.__name__, fn.__defaults__, fn.__closure__)
    new.__qualname__, new.__module__, new.__doc__ = fn.__qualname__, fn.__module__, fn.__doc__
    memo[fn] = new
    return new


def _cacheable(fn) -> bool:
    """Whether numba can cache ``fn`` (it has a source file that is not the prompt's)."""
    path = getattr(fn.__code__, "co_filename", "")
    return path.endswith(".py")


_STEPS: dict = {}
_STEP_MEMO: dict = {}


def compile_step(fn):
    """A plain function of numbers (``robot.event_steps``'s, a law's), with the plain
    functions it calls by name, compiled by numba and inlined where a compiled executor calls
    it: the one source of a step that the NumPy program runs vectorized.

    Examples
    --------
    >>> from polyformation.robot.event_steps import level_one
    >>> compile_step(level_one)(True, True, False)  # doctest: +SKIP
    True
    """
    if fn not in _STEPS:
        _STEPS[fn] = numba.njit(inline="always", cache=_cacheable(fn), error_model="numpy")(
            _with_jitted_globals(fn, _STEP_MEMO))
    return _STEPS[fn]


def law_functions(law):
    """A formation law's two functions compiled (numba ``cfunc``: first-class functions, so
    that the compiled executors take any law without being compiled again), cached per law.

    Examples
    --------
    >>> from polyformation.model.formation_laws import formation_law
    >>> nv, vx = law_functions(formation_law("paper"))  # doctest: +SKIP
    >>> nv(0.0, -1.0, 3.0, 0.0, 0.0, 0.0, 1.0, 0.5, 0.0)  # doctest: +SKIP
    0.5
    """
    key = (law.name, law.non_vertex, law.vertex)
    if key not in _CFUNCS:
        memo: dict = {}
        _CFUNCS[key] = tuple(
            _cfunc(fn if fn is not None else spare, sig, memo)
            for fn, sig, spare in ((law.non_vertex, NON_VERTEX_SIG, _no_non_vertex),
                                   (law.vertex, VERTEX_SIG, _no_vertex)))
    return _CFUNCS[key]


def place_function(law):
    """A law's place function (``FormationLaw.cascade``: a law that passes places on)
    compiled as a first-class function (a numba ``cfunc``), cached per law; for a law without
    one, a function the executors never call (they run the law's two functions instead).

    Examples
    --------
    >>> from polyformation.model.formation_laws import formation_law
    >>> place_function(formation_law("cascade"))(0.0, 1.0, 0.0, 0.5, 1.0, 0.1)  # doctest: +SKIP
    2.5
    """
    key = ("place", law.name, law.cascade)
    if key not in _CFUNCS:
        _CFUNCS[key] = _cfunc(law.cascade if law.cascade is not None else _no_place, PLACE_SIG,
                              {})
    return _CFUNCS[key]


def _cfunc(fn, sig: str, memo: dict):
    return numba.cfunc(sig, cache=_cacheable(fn), error_model="numpy")(
        _with_jitted_globals(fn, memo))


def _no_non_vertex(q, q_prev, q_next, v, v_prev, v_next, dt, gain, beta):
    """(A law that passes places on has no non-vertex function: never called.)"""
    return math.nan


def _no_vertex(q, q_prev, v, v_prev, l_star, dt, gain, beta):
    """(Nor a vertex function.)"""
    return math.nan


def _no_place(q, q_prev, v, f_prev, step, dt):
    """(A law that sends velocities has no place function: never called.)"""
    return math.nan
