"""Simulated Crazyflies: full quadrotor dynamics from the ``crazyflow`` package (JAX and MuJoCo;
the ``crazyflie`` extra), one world with one drone per robot.

Each setpoint is a crazyflow state command (position, velocity fed forward, zero acceleration,
level attitude) for its onboard-style Mellinger controller, which runs at ``state_hz`` over
physics at ``physics_hz``; the simulator is stepped to the setpoint's time (at most one physics
step off, never drifting). What a robot senses is the simulator's true position.
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import warnings

import numpy as np

from ..errors import InputError
from .body import Body

__all__ = ["CrazyflowBody", "require_crazyflow", "DRONE_MODEL"]

#: The Crazyflie 2.x model of crazyflow used by default (the paper's drones are Crazyflie 2.x).
DRONE_MODEL = "cf2x_L250"


def require_crazyflow():
    """Import crazyflow, or one line saying how to install it.

    Examples
    --------
    >>> Sim, Control, Drone = require_crazyflow()  # doctest: +SKIP
    >>> Control.state.value  # doctest: +SKIP
    'state'
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    if "scipy" in sys.modules and os.environ.get("SCIPY_ARRAY_API") != "1":
        raise InputError("--body crazyflow needs SciPy's array API mode, and SciPy was "
                         "imported without it: set SCIPY_ARRAY_API=1 before anything imports "
                         "SciPy (or import crazyflow first)")
    try:
        # MuJoCo's MJX prints (to stdout) that its optional warp backend is missing
        with contextlib.redirect_stdout(io.StringIO()):
            import crazyflow  # noqa: F401  (first: an import-order clash with scipy was seen)
            from crazyflow.control import Control
            from crazyflow.drones import Drone
            from crazyflow.sim import Sim
    except ImportError as e:
        raise InputError("--body crazyflow needs the crazyflie extra: "
                         f"pip install 'polyformation[crazyflie]' ({e})") from None
    _quiet_mujoco()
    return Sim, Control, Drone


def _quiet_mujoco() -> None:
    """MuJoCo writes its warnings to MUJOCO_LOG.TXT in the working folder; keep them in
    Python's ``warnings`` instead (crazyflow's scene building warns on every build)."""
    import mujoco

    mujoco.set_mju_user_warning(lambda msg: warnings.warn(f"MuJoCo: {msg}", stacklevel=2))


class CrazyflowBody(Body):
    """``n`` simulated Crazyflies in one crazyflow world.

    Examples
    --------
    >>> body = CrazyflowBody(7)  # doctest: +SKIP
    >>> body.start(q0)  # doctest: +SKIP
    """

    name = "crazyflow"

    def __init__(self, n: int, setpoint_hz: float = 50.0, *, physics_hz: int = 500,
                 state_hz: int = 100, drone: str = DRONE_MODEL, seed: int = 0) -> None:
        super().__init__(n, setpoint_hz)
        Sim, Control, Drone = require_crazyflow()
        try:
            model = Drone(drone)
        except ValueError:
            raise InputError(f"unknown crazyflow drone model '{drone}' "
                             f"(models: {', '.join(d.value for d in Drone)})") from None
        if physics_hz % state_hz:
            raise InputError(f"physics rate {physics_hz} Hz is not a multiple of the "
                             f"controller's {state_hz} Hz")
        import jax.numpy as jnp

        self._jnp = jnp
        with warnings.catch_warnings():  # crazyflow's scene building warns on every build
            warnings.simplefilter("ignore")
            self.sim = Sim(n_worlds=1, n_drones=self.n, control=Control.state, drone=model,
                           freq=physics_hz, state_freq=state_hz, rng_key=seed)
        self.physics_hz = physics_hz
        self.drone = drone
        self._steps = 0
        self._cmd = np.zeros((1, self.n, 16))
        self._cmd[..., 12] = 1.0  # level attitude, quaternion (x, y, z, w)

    def _place(self, ground):
        sim, jnp = self.sim, self._jnp
        sim.reset()
        pos = jnp.asarray(ground[None, :, :])
        sim.data = sim.data.replace(states=sim.data.states.replace(pos=pos))
        self._steps = 0
        return self._read()

    def _read(self) -> np.ndarray:
        return np.array(self.sim.data.states.pos[0], dtype=float)

    def velocity(self) -> np.ndarray:
        """The drones' true velocities ``(n, 3)``."""
        return np.array(self.sim.data.states.vel[0], dtype=float)

    def _setpoint(self, t, pos, vel, phase):
        cmd = self._cmd
        cmd[0, :, 0:3] = pos
        cmd[0, :, 3:6] = vel
        self.sim.state_control(cmd)
        target = int(round(t * self.physics_hz))
        if target > self._steps:
            self.sim.step(target - self._steps)
            self._steps = target
        flown = self._read()
        if not np.all(np.isfinite(flown)):
            from .body import BodyError

            raise BodyError(f"the crazyflow simulation diverged at t = {t:.2f} s")
        return flown

    def close(self) -> None:
        try:
            self.sim.close()
        except Exception:  # pragma: no cover - closing a headless sim
            pass
