"""A formation law as a plugin: the midpoint law without the neighbours' velocities fed forward,
and vertex robots that track their offset with half the gain. It is no better than the paper's
law (it forms more slowly); it shows the one file a new law takes.

Use it from the command line, in robot processes too (they inherit the variable):

    PYTHONPATH=examples/plugins POLYFORMATION_PLUGINS=midpoint_only_law \\
        polyform run triangle-7 --law midpoint-only

The two functions use arithmetic only and act on each coordinate alike, so that NumPy runs them
on arrays of any shape and numba compiles them for the compiled robot and the mission kernel.
``tests/test_toy_law.py`` runs this file on every executor.
"""

from polyformation.model.formation_laws import FORMATION_LAWS, FormationLaw


def non_vertex(q, q_prev, q_next, v, v_prev, v_next, dt, gain, beta):
    """A non-vertex robot: ``gain/2 (q_prev + q_next - 2 q)``."""
    out = q_prev + q_next
    out = out - 2.0 * q
    out *= 0.5 * gain
    return out


def vertex(q, q_prev, v, v_prev, l_star, dt, gain, beta):
    """A vertex robot: ``gain/2 (q_prev - q - l*)``."""
    out = q_prev - q
    out = out - l_star
    out *= 0.5 * gain
    return out


FORMATION_LAWS.register(FormationLaw(
    "midpoint-only", "the midpoint without feed-forward (an example plugin)",
    params=("alpha", "dt"), non_vertex=non_vertex, vertex=vertex, uses_sigma=False),
    replace=True)
