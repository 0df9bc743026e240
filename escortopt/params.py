"""All parameters of the coordinated escort problem, in one place.

Frozen dataclasses, one per concern, gathered in :class:`Config`:

* :class:`Scenario` -- the world: map, objects, start, goal (paper values).
* :class:`Objects`  -- how the true objects move (``[objects]``: static, the paper; cv; pursuers).
* :class:`Dynamics` -- the control period ``dt`` (chosen).
* :class:`Robots`   -- each role's motion model, a :class:`Robot` each (``[robots.pa]``,
  ``[robots.ea]``: the paper's unicycles by default, the kinematic bicycle, or a CasADi step).
* :class:`Sensor`   -- the escorts' range sensor (values chosen).
* :class:`Task`     -- the reach-avoid task and the episode's success/failure rules.
* :class:`Planner`  -- Dec-CEM settings and the reward estimator.
* :class:`Comms`    -- the communication channel (delay, loss, range, blackout).
* :class:`Solvers`  -- the other solvers' settings (``[solvers.ipopt]``, ``[solvers.scp]``, ``[solvers.ilqr]``,
  ``[solvers.cma_es]``, ``[solvers.icem]``, ``[solvers.mppi]``, ``[solvers.predictive_sampling]``).

Values the paper gives are marked *paper*; every other value is a choice (docs/model.md)
with its reason next to it.  Every field is validated when the dataclass is built, so a
bad value fails before any work starts with a :class:`ConfigError` that names the field
and the allowed range.  :func:`load_config` reads a TOML file whose tables ``[scenario]``,
``[dynamics]``, ``[robots.pa]``, ``[robots.ea]``, ``[sensor]``, ``[task]``, ``[planner]``, ``[comms]``,
``[solvers.*]`` and top-level keys ``method``, ``escorts``, ``seed`` override any field (``[objects]`` and
``[belief]`` too).  The file is read by :mod:`escortopt.config_files` (a regular file of
at most 16 MiB, UTF-8, TOML); a configuration of an older escortopt (``[dynamics] pa_speed /
ea_speed / u_max``, Dec-CEM's settings in ``[planner]``) is read as the run it was by
:mod:`escortopt.migrations`.  :class:`ConfigError`, :func:`read_config_text` and the retired
settings (``RETIRED_CEM``, ``RETIRED_TAG``) are importable from here too.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config_errors import SHOWN_ITEMS as SHOWN_ITEMS
from .config_errors import ConfigError
from .config_errors import show as _show
from .config_files import MAX_CONFIG_BYTES as MAX_CONFIG_BYTES
from .config_files import file_kind, read_toml
from .config_files import read_config_text as read_config_text
from .methods import BLIND, METHODS, ROLES
from .migrations import RETIRED_CEM, migrate, refuse_retired
from .migrations import RETIRED_TAG as RETIRED_TAG
from .migrations import retired as retired

MAX_STEPS = 1e6
"""Most steps an episode may have (task.time_limit / dynamics.dt)."""

MAX_SEED = 2**63 - 1
"""The largest seed (``seed``, ``escortopt run --seed``; a study's ``--base-seed``)."""


# ---------------------------------------------------------------------------- checks


def _finite(name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{name} must be a number, got {_show(value)}")
    try:
        v = float(value)
    except OverflowError:  # an integer beyond the float range
        raise ConfigError(f"{name} must be a finite number, got an integer with {len(str(value))} digits") from None
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite, got {_show(value)}")
    return v


def _positive(name: str, value: Any) -> None:
    if _finite(name, value) <= 0:
        raise ConfigError(f"{name} must be > 0, got {_show(value)}")


def _in_range(name: str, value: Any, lo: float, hi: float, *, lo_open=False, hi_open=False) -> None:
    v = _finite(name, value)
    below = v <= lo if lo_open else v < lo
    above = v >= hi if hi_open else v > hi
    if below or above:
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ConfigError(f"{name} must be in {lb}{lo:g}, {hi:g}{rb}, got {_show(value)}")


def _integer(name: str, value: Any, lo: int, hi: int | None = None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{name} must be an integer, got {_show(value)}")
    if value < lo or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ConfigError(f"{name} must be an integer {rng}, got {_show(value)}")


def _point(name: str, value: Any, dim: int = 2) -> tuple[float, ...]:
    if not isinstance(value, (tuple, list)) or len(value) != dim:
        raise ConfigError(f"{name} must be a list of {dim} numbers, got {_show(value)}")
    return tuple(_finite(f"{name}[{k}]", v) for k, v in enumerate(value))


# ---------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class Scenario:
    """The world the robots move in (all lengths in metres)."""

    map_size: float = 100.0
    """Side of the square map [0, map_size]^2 (paper: 100)."""
    n_objects: int = 20
    """Number of uncertain objects (paper: 20). Ignored when ``objects`` is given."""
    object_region: tuple[float, float] = (20.0, 80.0)
    """Objects are drawn uniformly in [lo, hi]^2 (paper: [20, 80])."""
    objects: tuple[tuple[float, float], ...] | None = None
    """Explicit true object positions (N, 2); None draws them from the seed."""
    start: tuple[float, float] = (10.0, 50.0)
    """Start position of every robot (paper: (10, 50))."""
    start_heading: float = 0.0
    """Initial heading of every robot, rad (0 = +x, towards the goal)."""
    goal: tuple[float, float] = (90.0, 50.0)
    """Goal of the principal agent (paper: (90, 50))."""
    n_principals: int = 1
    """Number of principal agents (paper: 1)."""
    principal_spacing: float = 5.0
    """With several PAs, PA j starts and ends offset by j*spacing in y (centred); a
    choice so that several PAs are distinct tasks."""
    prior_variance: float = 25.0
    """Prior variance of each object's position per axis, m^2 (paper: 25)."""

    def __post_init__(self) -> None:
        _in_range("scenario.map_size", self.map_size, 0, 1e5, lo_open=True)
        lo, hi = _point("scenario.object_region", self.object_region)
        if not (0 <= lo < hi <= self.map_size):
            raise ConfigError(
                f"scenario.object_region must satisfy 0 <= lo < hi <= map_size={self.map_size}, "
                f"got {_show(self.object_region)}")
        object.__setattr__(self, "object_region", (lo, hi))
        if self.objects is not None:
            if not isinstance(self.objects, (tuple, list)):
                raise ConfigError(f"scenario.objects must be a list of [x, y] pairs, got {_show(self.objects)}")
            objs = tuple(_point(f"scenario.objects[{i}]", o) for i, o in enumerate(self.objects))
            for i, o in enumerate(objs):
                if not all(0 <= c <= self.map_size for c in o):
                    raise ConfigError(
                        f"scenario.objects[{i}] must lie inside the map [0, {self.map_size}]^2, got {_show(o)}")
            object.__setattr__(self, "objects", objs)
            object.__setattr__(self, "n_objects", len(objs))
        _integer("scenario.n_objects", self.n_objects, 0, 100_000)
        for name in ("start", "goal"):
            p = _point(f"scenario.{name}", getattr(self, name))
            if not all(0 <= c <= self.map_size for c in p):
                raise ConfigError(f"scenario.{name} must lie inside the map [0, {self.map_size}]^2, got {_show(p)}")
            object.__setattr__(self, name, p)
        _finite("scenario.start_heading", self.start_heading)
        _integer("scenario.n_principals", self.n_principals, 1, 100)
        _in_range("scenario.principal_spacing", self.principal_spacing, 0, self.map_size)
        half = (self.n_principals - 1) / 2 * self.principal_spacing
        for name in ("start", "goal"):
            y = getattr(self, name)[1]
            if not 0 <= y - half <= y + half <= self.map_size:
                raise ConfigError(f"scenario.principal_spacing must keep all {self.n_principals} principals' "
                                  f"{name}s inside the map (y {y} +- {half}), got {self.principal_spacing}")
        # beyond these the information form under- or overflows in double precision
        _in_range("scenario.prior_variance", self.prior_variance, 1e-9, 1e6)


OBJECT_MOTIONS = ("static", "cv", "pursuer")
MAX_OBJECT_SPEED = 100.0
"""m/s: beyond it an object crosses the 100 m map in a second."""
MIN_Q = 1e-12
"""The smallest nonzero objects.q, m^2/s^3: below it no object's velocity wanders by even
1 mm/s over the longest episode (sqrt(q t), t up to 1e6 s), and far below it the process
noise q dt^3 / 3 underflows the double range (at dt = 1e-6 s below about 1e-290)."""


@dataclass(frozen=True)
class Objects:
    """How the true objects move (docs/model.md, Moving objects; beyond the paper, whose objects stand still).

    At the map's edge an object is reflected: a coordinate that would leave
    [0, map_size] is mirrored back and that velocity component reversed, once per edge
    crossed however long the step (no filter models
    this; it is rare for the speeds studied: an object starting in the object region needs
    20 m to reach the edge)."""

    motion: str = "static"
    """'static' (the paper), 'cv' (nearly constant velocity: initial speed ~ U[0, v_obj],
    heading uniform, velocity perturbed by white acceleration of spectral density q) or
    'pursuer' (every object heads for the nearest active PA at v_p)."""
    v_obj: float = 1.0
    """Speed cap of a 'cv' object's initial velocity, m/s (half the PA's 2 m/s: an object
    that can keep pace with the escorts' sweep but not with the PA).  Also sets the
    motion-aware belief's prior velocity variance, v_obj^2 / 6 per axis."""
    q: float = 0.01
    """White-acceleration spectral density of 'cv' objects, m^2/s^3 (the motion-aware
    belief's own model, docs/model.md, Moving objects): the velocity wanders by sqrt(q t),
    0.6 m/s over a 40 s episode, comparable with v_obj.  0, or in [1e-12, 100] (below
    1e-12 no velocity wanders even 1 mm/s)."""
    pursuers: int = 0
    """How many of the objects (the first ones) are pursuers whatever ``motion`` says: 2
    with motion 'cv' gives 2 pursuers among cv objects."""
    v_p: float = 1.0
    """A pursuer's speed, m/s (half the PA's: it cannot catch the PA from behind but can
    cut it off)."""
    velocities: tuple[tuple[float, float], ...] | None = None
    """Initial velocities (N, 2), m/s, of the objects given in scenario.objects (motion
    'cv'); None draws them from the seed."""

    def __post_init__(self) -> None:
        if self.motion not in OBJECT_MOTIONS:
            raise ConfigError(f"objects.motion must be one of {OBJECT_MOTIONS}, got {_show(self.motion)}")
        _in_range("objects.v_obj", self.v_obj, 0, MAX_OBJECT_SPEED)
        if _finite("objects.q", self.q) != 0 and not MIN_Q <= self.q <= 100:
            raise ConfigError(f"objects.q must be 0 or in [{MIN_Q:g}, 100] m^2/s^3, got {_show(self.q)}")
        _integer("objects.pursuers", self.pursuers, 0, 100_000)
        _in_range("objects.v_p", self.v_p, 0, MAX_OBJECT_SPEED)
        if self.velocities is not None:
            if not isinstance(self.velocities, (tuple, list)):
                raise ConfigError(f"objects.velocities must be a list of [vx, vy] pairs, got {_show(self.velocities)}")
            vel = tuple(_point(f"objects.velocities[{i}]", v) for i, v in enumerate(self.velocities))
            for i, v in enumerate(vel):
                if math.hypot(*v) > MAX_OBJECT_SPEED:
                    raise ConfigError(f"objects.velocities[{i}] must have a speed of at most "
                                      f"{MAX_OBJECT_SPEED:g} m/s, got {_show(v)}")
            object.__setattr__(self, "velocities", vel)

    @property
    def moving(self) -> bool:
        """Whether any true object moves."""
        return self.motion != "static" or self.pursuers > 0


@dataclass(frozen=True)
class Dynamics:
    """The control period every robot shares (each robot's motion model is in [robots])."""

    dt: float = 1.0
    """Control period, s. Chosen: the PA moves 2 m per step, below the 3 m object radius,
    so a step cannot jump over an object; 40 s crossing = 40 plans per episode."""

    def __post_init__(self) -> None:
        _in_range("dynamics.dt", self.dt, 1e-6, 10)


ROBOT_MODELS = ("unicycle", "bicycle", "casadi")


@dataclass(frozen=True)
class Robot:
    """One role's motion model (escortopt.robots) and its parameters.  Only the fields of
    the chosen ``model`` are used; every field is validated."""

    model: str = "unicycle"
    """'unicycle' (the paper's: fixed speed, turn rate), 'bicycle' (kinematic bicycle,
    centre-of-gravity form: acceleration and steering angle) or 'casadi' (your own robot,
    a CasADi step function saved to ``step_file``)."""
    speed: float = 2.0
    """Unicycle: forward speed, m/s (paper: PA 2, EA 4)."""
    u_max: float = 0.6
    """Unicycle: turn-rate bound, rad/s. Chosen: PA turning radius 3.3 m, tight enough to
    weave between objects 5-10 m apart, wide enough that the goal radius (5 m) is
    reachable."""
    l_f: float = 0.8
    """Bicycle: centre of gravity to front axle, m. Chosen with l_r: a 1.6 m wheelbase (a
    small car-like robot) whose tightest turn at delta_max is the unicycle PA's 3.3 m."""
    l_r: float = 0.8
    """Bicycle: centre of gravity to rear axle, m (centred: beta = atan(tan(delta) / 2))."""
    delta_max: float = 0.46
    """Bicycle: steering-angle bound, rad. Chosen inside the field's usual 0.4-0.5 rad so
    that the turning radius l_r / sin(beta_max) is 3.33 m, the unicycle PA's v / u_max."""
    a_min: float = -3.0
    """Bicycle: strongest braking, m/s^2 (the field's usual MPC bound): a stop from 2 m/s
    takes 0.67 s and 0.67 m."""
    a_max: float = 2.0
    """Bicycle: strongest acceleration, m/s^2 (the field's usual bound): 0 to 2 m/s in
    one step."""
    v_max: float = 2.0
    """Bicycle: top speed, m/s. Chosen: the unicycle's speed of the role (PA 2, EA 4), so
    a bicycle can go as fast as the paper's robot and also slower."""
    v_start: float = 2.0
    """Bicycle: speed at the start, m/s (the top speed: the start matches the unicycle's)."""
    step_file: str | None = None
    """casadi: a file saved by casadi.Function.save: (state, control, dt[, params]) ->
    next_state, the state starting with (x, y, heading)."""
    control_lower: tuple[float, ...] | None = None
    """casadi: lower bound of each control."""
    control_upper: tuple[float, ...] | None = None
    """casadi: upper bound of each control."""
    parameters: tuple[float, ...] = ()
    """casadi: the step function's parameter vector (its 4th input), if it has one."""
    start_extra: tuple[float, ...] = ()
    """casadi: the start state's components after (x, y, heading)."""
    max_speed: float | None = None
    """casadi: the fastest the robot can go, m/s: bounds its reach for the object culling
    (unset: no culling)."""
    speed_index: int | None = None
    """casadi: which state component is the speed (for records and figures); unset: the
    speed is reported as max_speed."""
    state_lower: tuple[float, ...] | None = None
    """casadi: bounds the gradient solvers keep the states within at the nodes (unset:
    none; use a large number for an unbounded component)."""
    state_upper: tuple[float, ...] | None = None
    """casadi: upper state bounds at the nodes (unset: none)."""
    substeps: int = 20
    """casadi: sub-steps per step of the collision check (its path is known only there)."""

    def validate(self, name: str) -> None:
        """Check every field; ``name`` is the section ('robots.pa', ...) for the messages."""
        if self.model not in ROBOT_MODELS:
            raise ConfigError(f"{name}.model must be one of {ROBOT_MODELS}, got {_show(self.model)}")
        _in_range(f"{name}.speed", self.speed, 0, 1e3, lo_open=True)
        _in_range(f"{name}.u_max", self.u_max, 0, 10, lo_open=True)
        _in_range(f"{name}.l_f", self.l_f, 0, 100, lo_open=True)
        _in_range(f"{name}.l_r", self.l_r, 0, 100, lo_open=True)
        _in_range(f"{name}.delta_max", self.delta_max, 0, 1.5, lo_open=True)
        _in_range(f"{name}.a_min", self.a_min, -1e3, 0, hi_open=True)
        _in_range(f"{name}.a_max", self.a_max, 0, 1e3, lo_open=True)
        _in_range(f"{name}.v_max", self.v_max, 0, 1e3, lo_open=True)
        _in_range(f"{name}.v_start", self.v_start, 0, self.v_max)
        _integer(f"{name}.substeps", self.substeps, 1, 10_000)
        if self.model != "casadi":
            return
        if not isinstance(self.step_file, str) or not self.step_file:
            raise ConfigError(f"{name}.step_file must name a file saved by casadi.Function.save, got "
                              f"{_show(self.step_file)}")
        path = Path(self.step_file)
        if not path.is_file():  # a regular file (a FIFO or a device would block or never end)
            try:
                kind = f" ({file_kind(path.stat().st_mode)})"
            except (OSError, ValueError):
                kind = ""
            raise ConfigError(f"{name}.step_file {_show(self.step_file)} is not a file{kind}")
        nx, nu, n_p = _step_signature(name, self.step_file)
        lo = _vector(f"{name}.control_lower", self.control_lower)
        hi = _vector(f"{name}.control_upper", self.control_upper)
        if len(lo) != len(hi) or not lo:
            raise ConfigError(f"{name}.control_lower and control_upper must be lists of one number per control "
                              f"of the same length, got {_show(self.control_lower)} and {_show(self.control_upper)}")
        if len(lo) != nu:
            raise ConfigError(f"{name}.control_lower and control_upper must have one bound per control of the "
                              f"step function ({nu}), got {len(lo)}")
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if not a < b:
                raise ConfigError(f"{name}.control_lower[{i}] must be below control_upper[{i}], got {a} and {b}")
        for field_name, size, what in (("parameters", n_p, "the step function's 4th input"),
                                       ("start_extra", nx - 3, "the state's components after (x, y, heading)")):
            values = _vector(f"{name}.{field_name}", getattr(self, field_name))
            if len(values) != size:
                raise ConfigError(f"{name}.{field_name} must have {size} value{'s' * (size != 1)} ({what}), "
                                  f"got {len(values)}")
        if self.max_speed is not None:
            _in_range(f"{name}.max_speed", self.max_speed, 0, 1e3, lo_open=True)
        if self.speed_index is not None:
            _integer(f"{name}.speed_index", self.speed_index, 0, nx - 1)
        bounds = {}
        for side in ("state_lower", "state_upper"):
            if getattr(self, side) is not None:
                bounds[side] = _vector(f"{name}.{side}", getattr(self, side))
                if len(bounds[side]) != nx:
                    raise ConfigError(f"{name}.{side} must have one bound per state component ({nx}), "
                                      f"got {len(bounds[side])}")
        if len(bounds) == 2:
            for i, (a, b) in enumerate(zip(bounds["state_lower"], bounds["state_upper"], strict=True)):
                if a > b:
                    raise ConfigError(f"{name}.state_lower[{i}] must be at most state_upper[{i}], got {a} and {b}")


def step_file_sha256(path: str | Path) -> str:
    """The SHA-256 (hex) of a robot's step file: what identifies the robot (its path does not:
    the file may be edited).  OSError if it cannot be read."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(2**20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _step_signature(name: str, step_file: str) -> tuple[int, int, int]:
    """(nx, nu, n_params) of the step function in ``step_file``, or a one-line ConfigError
    naming ``name``.step_file: it cannot be read, is not a CasADi function, or is not one
    ``(state, control, dt[, params]) -> next_state`` of column vectors, with a scalar dt,
    whose state starts with (x, y, heading) and keeps its size."""
    try:
        sha = step_file_sha256(step_file)
    except OSError as exc:
        raise ConfigError(f"{name}.step_file {step_file!r} cannot be read ({exc.strerror or exc})") from None
    try:
        return _load_step_signature(step_file, sha)
    except _BadStep as exc:
        raise ConfigError(f"{name}.step_file {step_file!r} {exc}") from None


class _BadStep(Exception):
    """What is wrong with a step file (the end of a ConfigError's sentence)."""


@functools.lru_cache(maxsize=64)
def _load_step_signature(path: str, sha256: str) -> tuple[int, int, int]:
    """:func:`_step_signature` of the file at ``path`` whose content has this hash (the hash
    is the cache's key: an edited file is read again)."""
    import casadi as ca

    try:
        fn = ca.Function.load(path)
    except Exception as exc:  # CasADi's deserializer: RuntimeError with its assertion's text
        lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
        raise _BadStep(f"must be a file saved by casadi.Function.save: CasADi cannot read it "
                       f"({lines[-1] if lines else type(exc).__name__})") from None
    signature = "(state, control, dt[, params]) -> next_state"
    if fn.n_in() not in (3, 4) or fn.n_out() != 1:
        raise _BadStep(f"must hold a step {signature}: {fn.name()!r} has {fn.n_in()} input(s) and "
                       f"{fn.n_out()} output(s)")
    for i, what in enumerate(("state", "control", "dt", "params")[:fn.n_in()]):
        rows, cols = fn.size1_in(i), fn.size2_in(i)
        if cols != 1 or (what == "dt" and rows != 1):
            must = "a scalar" if what == "dt" else "a column vector"
            raise _BadStep(f"must hold a step {signature} whose {what} is {must}: input {i} of {fn.name()!r} "
                           f"is {rows} x {cols}")
    nx = fn.size1_in(0)
    if nx < 3 or fn.size1_out(0) != nx or fn.size2_out(0) != 1:
        raise _BadStep(f"must hold a step whose state starts with (x, y, heading) and keeps its size: "
                       f"{fn.name()!r} maps {nx} states to {fn.size1_out(0)} x {fn.size2_out(0)}")
    if fn.is_a("MXFunction"):
        try:
            fn.expand()  # the samplers inline it as an SX graph (escortopt.robots.CasadiRobot)
        except Exception as exc:
            lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
            raise _BadStep(f"must hold a step CasADi can expand to scalar operations "
                           f"({lines[-1] if lines else type(exc).__name__})") from None
    return nx, fn.size1_in(1), fn.size1_in(3) if fn.n_in() == 4 else 0


def _vector(name: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, (tuple, list)):
        raise ConfigError(f"{name} must be a list of numbers, got {_show(value)}")
    return tuple(_finite(f"{name}[{k}]", v) for k, v in enumerate(value))


@dataclass(frozen=True)
class Robots:
    """The motion model of each role: principals ([robots.pa]) and escorts ([robots.ea])."""

    pa: Robot = field(default_factory=Robot)
    """The principal agents' model (paper: unicycle at 2 m/s)."""
    ea: Robot = field(default_factory=lambda: Robot(speed=4.0, v_max=4.0, v_start=4.0))
    """The escort agents' model (paper: unicycle at 4 m/s)."""

    def __post_init__(self) -> None:
        for role in ROLES:
            spec = getattr(self, role)
            if not isinstance(spec, Robot):
                raise ConfigError(f"robots.{role} must be a table of robot parameters, got {_show(spec)}")
            spec.validate(f"robots.{role}")


@dataclass(frozen=True)
class Sensor:
    """Escort range sensor: y = o + eps, eps ~ N(0, noise_std^2 I), if |o - x| < range
    (and the object is detected, with probability detection_probability)."""

    range: float = 10.0
    """Sensing range R_S, m. Chosen: a 20 m swath, so 1-3 escorts cover a useful but not
    complete part of the 60 x 60 m object region in the PA's 40 s crossing."""
    noise_std: float = 1.0
    """Measurement noise standard deviation sigma, m. Chosen: one measurement cuts the
    prior variance from 25 to 0.96 m^2, below the object radius squared."""
    detection_probability: float = 1.0
    """p_D: probability that an object within range is detected at a step, independently
    per escort and step (paper: 1, every object in range is measured).  The paper's
    prediction (planner.prediction = 'mean') assumes 1; 'detection' and
    belief.negative_information use it."""

    def __post_init__(self) -> None:
        _in_range("sensor.range", self.range, 0, 1e5, lo_open=True)
        _in_range("sensor.detection_probability", self.detection_probability, 0, 1, lo_open=True)
        # the information weight noise_std^-2 must stay a normal double
        _in_range("sensor.noise_std", self.noise_std, 1e-6, 1e6)


BELIEF_MOTIONS = ("auto", "static", "cv")


@dataclass(frozen=True)
class BeliefSettings:
    """How the belief is updated (beyond the paper's additive information update)."""

    negative_information: bool = False
    """A look that finds nothing updates the belief of every object it missed, by moment
    matching (docs/model.md, Escorts that search; escortopt.belief.Belief.observe); the beliefs are then full 2 x 2
    covariances.  Off: the paper's update, where a miss changes nothing."""

    motion: str = "auto"
    """The belief's motion model (docs/model.md, Moving objects): 'static' (the paper: an object stays where it
    is believed to be), 'cv' (a constant-velocity Kalman filter per object with the
    objects' q and a velocity prior of variance objects.v_obj^2 / 6) or 'auto' ('cv' when
    the objects move, else 'static').  'static' in a moving world is the baseline that
    shows what modelling motion is worth."""

    def __post_init__(self) -> None:
        if not isinstance(self.negative_information, bool):
            raise ConfigError(f"belief.negative_information must be true or false, "
                              f"got {_show(self.negative_information)}")
        if self.motion not in BELIEF_MOTIONS:
            raise ConfigError(f"belief.motion must be one of {BELIEF_MOTIONS}, got {_show(self.motion)}")


@dataclass(frozen=True)
class Task:
    """The reach-avoid task (planning model) and the episode's judging rules."""

    p_obstacle: float = 0.95
    """P_O, peak probability that passing over an object's centre fails. Chosen below 1 so
    log P_avoid stays finite."""
    object_radius: float = 3.0
    """r_O, length scale of the avoid term, m. Chosen: 1.5x the collision radius, so the
    planner keeps a margin."""
    reach_scale: float = 25.0
    """r_D, length scale of the reach term, m. Chosen: 25 m keeps the reach gradient
    strong against 20 avoid terms (with 20 m a prototype PA stalled)."""
    collision_radius: float = 2.0
    """A PA whose path passes within this distance of a TRUE object has collided, m."""
    goal_radius: float = 5.0
    """A PA whose path passes within this distance of its goal has reached it, m. Chosen
    above the PA turning radius (3.3 m) so it cannot orbit the goal."""
    time_limit: float = 100.0
    """Episode time limit, s. Chosen: 2.5x the 40 s straight crossing."""

    def __post_init__(self) -> None:
        _in_range("task.p_obstacle", self.p_obstacle, 0, 1, hi_open=True)
        _in_range("task.object_radius", self.object_radius, 1e-3, 1e5)
        _in_range("task.reach_scale", self.reach_scale, 1e-3, 1e5)
        _in_range("task.collision_radius", self.collision_radius, 0, 1e5, lo_open=True)
        _in_range("task.goal_radius", self.goal_radius, 0, 1e5, lo_open=True)
        _in_range("task.time_limit", self.time_limit, 0, 1e6, lo_open=True)


@dataclass(frozen=True)
class Comms:
    """The communication channel between robots (escortopt.comms): what is delivered, when.

    Every message (a planner's distribution, an escort's measurements) is broadcast; the
    channel delivers it to each other robot separately, after ``delay`` exchanges, unless
    it is lost for that receiver.  An exchange is the end of a planning round, or the
    measurement exchange that starts every step.  The defaults are the paper's
    synchronous, lossless channel.
    """

    delay: int = 0
    """Exchanges a message waits before delivery (0: at the end of the round it was sent in)."""
    loss: float = 0.0
    """Independent probability that a message is lost for one receiver."""
    range: float | None = None
    """Comms range, m: beyond it a message is also lost with probability
    1 - exp(-(distance - range) / range_scale). None: unlimited."""
    range_scale: float = 10.0
    """Length over which the loss beyond the comms range grows, m."""
    blackout: bool = False
    """No message is ever delivered (every robot plans alone on its own measurements)."""

    def __post_init__(self) -> None:
        _integer("comms.delay", self.delay, 0, 10_000)
        _in_range("comms.loss", self.loss, 0, 1)
        if self.range is not None:
            _positive("comms.range", self.range)
        _positive("comms.range_scale", self.range_scale)
        if not isinstance(self.blackout, bool):
            raise ConfigError(f"comms.blackout must be true or false, got {_show(self.blackout)}")

    @property
    def perfect(self) -> bool:
        """True for the synchronous, lossless channel."""
        return self == Comms()


ESTIMATORS = ("closed", "exact")
ACTIONS = ("mean", "sample")
BACKENDS = ("numba", "numpy")
PREDICTIONS = ("mean", "detection")


@dataclass(frozen=True)
class Planner:
    """The planning problem every solver is given, and the team's rounds: the horizon, the
    avoid-probability estimator, the escorts' prediction and the samplers' backend.  Dec-CEM's
    own settings are [solvers.cem] (before escortopt 0.2 they were here too, and a config
    that puts them here is still read, see :func:`_move_cem_fields`)."""

    horizon: int = 20
    """T, planning horizon in steps (20 s at dt = 1: half the crossing)."""
    rounds: int = 2
    """Communication rounds per replanning step (with Dec-CEM's 5 iterations: 10 CEM
    iterations per step); two rounds let each escort react once to the PA's refined
    distribution."""
    estimator: str = "closed"
    """Avoid-probability estimator the planners use: 'closed' (paper, product of
    per-step expectations) or 'exact' (Gauss-Hermite over each object's position)."""
    quadrature_points: int = 6
    """Gauss-Hermite points per axis for the exact estimator (6 x 6 = 36 nodes)."""
    backend: str = "numba"
    """Sampler hot path: 'numba' (compiled kernels, escortopt.kernels; prunes avoid terms
    below exp(-40)) or 'numpy' (the vectorised reference). Same rewards to 1e-9."""
    prediction: str = "mean"
    """How the escorts predict what their planned looks will measure: 'mean' (the paper: a
    pose within range of the belief mean counts one measurement) or 'detection' (the
    probability that the object is within range, looks along a path correlated, and the
    expected variance over detect and miss: escortopt.prediction)."""

    def __post_init__(self) -> None:
        _integer("planner.horizon", self.horizon, 1, 1000)
        _integer("planner.rounds", self.rounds, 1, 10_000)
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"planner.estimator must be one of {ESTIMATORS}, got {_show(self.estimator)}")
        _integer("planner.quadrature_points", self.quadrature_points, 1, 40)
        if self.backend not in BACKENDS:
            raise ConfigError(f"planner.backend must be one of {BACKENDS}, got {_show(self.backend)}")
        if self.prediction not in PREDICTIONS:
            raise ConfigError(f"planner.prediction must be one of {PREDICTIONS}, got {_show(self.prediction)}")


@dataclass(frozen=True)
class Cem:
    """Dec-CEM's settings (solvers.cem; the paper's planner, and the default solver)."""

    samples: int = 200
    """K, control sequences sampled per CEM iteration (a prototype's value: 200)."""
    elites: int = 20
    """N_e, best samples kept to refit the Gaussian (top-N_e, as the paper's code: 10%)."""
    iterations: int = 5
    """CEM iterations per communication round."""
    init_std: float = 0.5
    """sigma_0, initial standard deviation of every control, as a fraction of the control's
    half-range (0.5: 0.3 rad/s for the unicycle's turn rate in +-0.6)."""
    min_std: float = 0.01 / 0.6
    """Early stop: a CEM stops when the mean standard deviation, as a fraction of each
    control's half-range, falls below this (1/60: 0.01 rad/s for the unicycle's turn rate).
    Half of it floors every standard deviation so the distribution never collapses."""
    warm_start: bool = False
    """Start each step from the previous elite mean shifted by one step (an allowed
    option) instead of the paper's N(0, sigma_0^2). Off by default: a warm-started
    escort stays in the basin of its previous plan and cannot answer a teammate that
    already covers it (tests/test_coordination.py); the std is always reset to init_std."""
    action: str = "mean"
    """Applied control: 'mean' (elite mean, an allowed option) or 'sample' (paper)."""
    escort_samples: int | None = None
    """K of the escorts' CEMs, where it differs from the principals' (None: samples, as in
    the paper, where every robot samples alike).  Each robot scores its own samples against
    as many joint samples of its teammates, so the robots' budgets need not match; the
    detection-aware prediction costs in the escorts' rewards, so this is its price's knob."""
    escort_elites: int | None = None
    """N_e of the escorts' CEMs (None: elites, or with escort_samples set, the same fraction
    of it, rounded, at least 2)."""

    def __post_init__(self) -> None:
        _integer("solvers.cem.samples", self.samples, 2, 1_000_000)
        _integer("solvers.cem.elites", self.elites, 2, self.samples)
        if self.escort_samples is not None:
            _integer("solvers.cem.escort_samples", self.escort_samples, 2, 1_000_000)
        if self.escort_elites is not None:
            _integer("solvers.cem.escort_elites", self.escort_elites, 2, self.budget(True)[0])
        _integer("solvers.cem.iterations", self.iterations, 1, 10_000)
        # fractions of each control's half-range; far beyond 1 the samples are simply clipped
        _in_range("solvers.cem.init_std", self.init_std, 0, 1e6, lo_open=True)
        _in_range("solvers.cem.min_std", self.min_std, 0, 1e6, lo_open=True)
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"solvers.cem.warm_start must be true or false, got {_show(self.warm_start)}")
        if self.action not in ACTIONS:
            raise ConfigError(f"solvers.cem.action must be one of {ACTIONS}, got {_show(self.action)}")

    def budget(self, escort: bool) -> tuple[int, int]:
        """(samples, elites) of a principal's CEM (escort False) or an escort's."""
        if not escort or (self.escort_samples is None and self.escort_elites is None):
            return self.samples, self.elites
        samples = self.samples if self.escort_samples is None else self.escort_samples
        if self.escort_elites is not None:
            return samples, self.escort_elites
        return samples, max(2, min(samples, round(self.elites * samples / self.samples)))


QP_SOLVERS = ("CLARABEL", "OSQP")
SCP_MODELS = ("first", "second")


@dataclass(frozen=True)
class Ipopt:
    """IPOPT MPC (solvers.ipopt_mpc, the cem+ipopt polish and the centralised planner)."""

    max_iter: int = 100
    """IPOPT iterations per solve; reaching it is a failure (the previous plan is applied)."""
    centralised_max_iter: int = 200
    """The centralised planner's iteration limit (its problem has every robot's controls)."""
    tol: float = 1e-8
    """IPOPT's convergence tolerance (its default)."""
    sharpness: float = 2.0
    """The escorts' smooth range indicator logistic(sharpness (R_S^2 - d^2) / (2 R_S)), 1/m:
    2/m rises from 0.12 to 0.88 between 11 m and 9 m of the mean."""
    warm_start: bool = False
    """IPOPT's own warm start from the previous solution and bound multipliers (mu_init
    1e-8, warm_start_init_point, pushes 1e-9): faster re-solves near the last plan; off
    by default (IPOPT's defaults, as every stored study ran)."""
    restarts: int = 0
    """Extra starts per solve of the IPOPT MPC besides its shifted previous plan: the best
    ``restarts`` of solvers.cem.samples control sequences drawn from Dec-CEM's first
    distribution N(neutral, solvers.cem.init_std), scored on the reference objective with the
    teammates at their broadcast means; the best successful local optimum (on the reward
    IPOPT maximises) is kept.  0: one start (as every stored study ran).  A remedy for a
    local solver that stays in its previous basin (docs/solvers.md)."""
    broadcast_std: float = 0.0
    """Standard deviation an IPOPT robot broadcasts with its plan, as a fraction of each
    control's half-range, never below solvers.cem.min_std (0: that floor, as every stored study
    ran).  The teammates sample its plan from it: a wider one makes the escorts plan for
    the paths near the PA's plan too, as Dec-CEM's PA spread (about 0.25 after its first
    round) does."""

    def __post_init__(self) -> None:
        _integer("solvers.ipopt.max_iter", self.max_iter, 1, 100_000)
        _integer("solvers.ipopt.restarts", self.restarts, 0, 10_000)
        _in_range("solvers.ipopt.broadcast_std", self.broadcast_std, 0, 1e6)
        _integer("solvers.ipopt.centralised_max_iter", self.centralised_max_iter, 1, 100_000)
        _in_range("solvers.ipopt.tol", self.tol, 0, 1, lo_open=True)
        _in_range("solvers.ipopt.sharpness", self.sharpness, 0, 1e6, lo_open=True)
        if not isinstance(self.warm_start, bool):
            raise ConfigError(f"solvers.ipopt.warm_start must be true or false, got {_show(self.warm_start)}")

    def options(self, max_iter: int | None = None) -> dict[str, Any]:
        """The IPOPT options these settings mean."""
        opts: dict[str, Any] = {"print_level": 0, "sb": "yes", "max_iter": self.max_iter if max_iter is None
                                else max_iter, "tol": float(self.tol),
                                # iterates stay inside the box, where a rollout's own clip is inactive
                                "bound_relax_factor": 0.0}
        if self.warm_start:
            opts.update(WARM_IPOPT)
        return opts


WARM_IPOPT = {"mu_init": 1e-8, "warm_start_init_point": "yes", "warm_start_bound_push": 1e-9,
              "warm_start_mult_bound_push": 1e-9, "warm_start_slack_bound_push": 1e-9}
"""IPOPT options for a start point near the solution (``solvers.ipopt.warm_start``): a
small initial barrier parameter and IPOPT's own warm start with the previous bound
multipliers."""


@dataclass(frozen=True)
class Scp:
    """Sequential convex programming (solvers.scp): trust region and convergence."""

    max_iter: int = 50
    """SCP iterations per round; reaching it is a failure."""
    sharpness: float = 2.0
    """The escorts' smooth range indicator, 1/m (as solvers.ipopt.sharpness)."""
    model: str = "second"
    """'second' (saddle-free Newton: the Hessian's curvature magnitude) or 'first' (a
    proximal linear model)."""
    mu: float = 1e-6
    """Relative curvature floor of the second-order model; proximal weight of the first."""
    rho_init: float = 0.5
    """Initial trust region (inf-norm), as a fraction of each control's half-range (0.3
    rad/s for the unicycle)."""
    rho_min: float = 1e-5 / 0.6
    """Converged when the trust region falls below this fraction of the half-range."""
    rho_max: float = 2.0
    """Largest trust region, fraction of the half-range (2: the whole box)."""
    step_tol: float = 1e-6 / 0.6
    """Converged when an accepted step (inf-norm, fraction of the half-range) is smaller."""
    pred_tol: float = 1e-9
    """Converged when the predicted gain is below this, relative to 1 + |reward|."""
    qp_solver: str = "CLARABEL"
    """The cvxpy solver of the subproblem: 'CLARABEL' or 'OSQP'."""

    def __post_init__(self) -> None:
        _integer("solvers.scp.max_iter", self.max_iter, 1, 100_000)
        _in_range("solvers.scp.sharpness", self.sharpness, 0, 1e6, lo_open=True)
        if self.model not in SCP_MODELS:
            raise ConfigError(f"solvers.scp.model must be one of {SCP_MODELS}, got {_show(self.model)}")
        if self.qp_solver not in QP_SOLVERS:
            raise ConfigError(f"solvers.scp.qp_solver must be one of {QP_SOLVERS}, got {_show(self.qp_solver)}")
        for name in ("mu", "rho_init", "rho_min", "rho_max", "step_tol", "pred_tol"):
            _in_range(f"solvers.scp.{name}", getattr(self, name), 0, 1e6, lo_open=True)
        if not self.rho_min <= self.rho_init <= self.rho_max:
            raise ConfigError(f"solvers.scp.rho_init must be in [rho_min, rho_max] = [{self.rho_min:g}, "
                              f"{self.rho_max:g}], got {self.rho_init:g}")


@dataclass(frozen=True)
class Ilqr:
    """Control-limited iLQR / DDP (solvers.ilqr; Tassa, Mansard and Todorov 2014)."""

    max_iter: int = 100
    """iLQR iterations per round (backward pass, line search); reaching it is a failure, as
    solvers.ipopt.max_iter.  A warm re-solve of the PA needs about 3-10; 100 leaves room for
    a cold start far from the optimum (the escorts' rewards, with their block-diagonal
    model, converge linearly)."""
    tol: float = 1e-6
    """Converged when the inf-norm of the reward's projected gradient in the controls (each
    scaled by its half-range: nats per half-range) is below tol x (1 + |reward|).  1e-6: the
    reward is then within about 1e-10 relative of its local optimum (the error is the square
    of the gradient's); tighter costs iterations the linear convergence on escort rewards
    makes expensive."""
    ddp: bool = True
    """Add the dynamics' second-order terms (V_x . f_xx, f_uu, f_ux: full DDP) to the
    backward pass.  On: the unicycle's position is far from linear in its turn rates over a
    horizon, and Gauss-Newton iLQR (off) ignores that curvature: on the PA of
    tests/test_ilqr.py it had not converged after 100 iterations where DDP takes 7
    (docs/solvers.md)."""
    mu_init: float = 0.0
    """Initial Levenberg-Marquardt regularisation mu of Q_uu (added as mu I), in the reward's
    units per control unit squared.  0: the warm start (the shifted previous plan) is near
    the optimum, where the unregularised Newton-like step converges fastest; a failed
    backward pass raises it at once to mu_min."""
    mu_min: float = 1e-6
    """Smallest nonzero mu; below it mu drops to 0 (Tassa 2012's lambdaMin)."""
    mu_max: float = 1e10
    """Largest mu: a backward pass or line search that still fails there is a failure
    (Tassa 2012's lambdaMax)."""
    mu_factor: float = 1.6
    """The factor by which mu's growth rate rises after a failure and falls after a success
    (Tassa 2012's lambdaFactor 1.6: quadratic increase, gentle decrease)."""
    line_search_steps: int = 11
    """Step sizes alpha tried per iteration, 1 down to alpha_min, log-spaced (Tassa's iLQG
    default: 11 from 1 to 1e-3)."""
    alpha_min: float = 1e-3
    """The smallest line-search step (Tassa's iLQG default)."""
    armijo: float = 1e-4
    """A step alpha is accepted when the reward rises by at least armijo x the rise the
    quadratic model predicts (the usual Armijo constant, Nocedal and Wright 2006)."""
    sharpness: float = 2.0
    """The escorts' smooth range indicator, 1/m (as solvers.ipopt.sharpness)."""
    state_penalty: float = 100.0
    """Weight w of the augmented-Lagrangian term that keeps a model's bounded states (the
    bicycle's speed in [0, v_max]) within their bounds at the nodes, in nats per (state
    unit)^2: the multipliers then make the bound exact; 100 weighs a 0.1 m/s violation as
    1 nat, a few reach steps' worth, so the inner problems stay well scaled."""
    constraint_tol: float = 1e-6
    """Largest violation of a state bound accepted (the bicycle's speed, m/s); above it the
    augmented-Lagrangian multipliers are updated and iLQR runs on (within max_iter)."""
    broadcast_std: float = 0.0
    """Standard deviation an iLQR robot broadcasts with its plan, as a fraction of each
    control's half-range, never below solvers.cem.min_std (as solvers.ipopt.broadcast_std)."""

    def __post_init__(self) -> None:
        _integer("solvers.ilqr.max_iter", self.max_iter, 1, 100_000)
        _in_range("solvers.ilqr.tol", self.tol, 0, 1, lo_open=True)
        if not isinstance(self.ddp, bool):
            raise ConfigError(f"solvers.ilqr.ddp must be true or false, got {_show(self.ddp)}")
        _in_range("solvers.ilqr.mu_init", self.mu_init, 0, 1e12)
        _in_range("solvers.ilqr.mu_min", self.mu_min, 0, 1e12, lo_open=True)
        _in_range("solvers.ilqr.mu_max", self.mu_max, 0, 1e20, lo_open=True)
        if not self.mu_min <= self.mu_max:
            raise ConfigError(f"solvers.ilqr.mu_max must be >= mu_min = {self.mu_min:g}, got {self.mu_max:g}")
        _in_range("solvers.ilqr.mu_factor", self.mu_factor, 1, 1e3, lo_open=True)
        _integer("solvers.ilqr.line_search_steps", self.line_search_steps, 1, 1000)
        _in_range("solvers.ilqr.alpha_min", self.alpha_min, 0, 1, lo_open=True)
        _in_range("solvers.ilqr.armijo", self.armijo, 0, 1, hi_open=True)
        _in_range("solvers.ilqr.sharpness", self.sharpness, 0, 1e6, lo_open=True)
        _in_range("solvers.ilqr.state_penalty", self.state_penalty, 0, 1e12, lo_open=True)
        _in_range("solvers.ilqr.constraint_tol", self.constraint_tol, 0, 1e6, lo_open=True)
        _in_range("solvers.ilqr.broadcast_std", self.broadcast_std, 0, 1e6)

    def alphas(self) -> tuple[float, ...]:
        """The line search's steps, 1 down to alpha_min."""
        n = self.line_search_steps
        return tuple(1.0 if n == 1 else self.alpha_min ** (i / (n - 1)) for i in range(n))


@dataclass(frozen=True)
class CmaEs:
    """CMA-ES (solvers.cma_es, the ``cma`` package)."""

    budget: int | None = None
    """Reward evaluations per round; unset: CEM's budget, solvers.cem.samples x iterations."""
    popsize: int | None = None
    """Population size; unset: cma's default 4 + 3 ln(T nu)."""
    tolfun: float = 1e-10
    """cma's tolfun stop."""

    def __post_init__(self) -> None:
        if self.budget is not None:
            _integer("solvers.cma_es.budget", self.budget, 1, 10**9)
        if self.popsize is not None:
            _integer("solvers.cma_es.popsize", self.popsize, 2, 10**6)
        _in_range("solvers.cma_es.tolfun", self.tolfun, 0, 1e6)


SAMPLER_ACTIONS = ("best", "mean")


@dataclass(frozen=True)
class Icem:
    """iCEM (solvers.icem; Pinneri et al. 2020): CEM with colored noise, a decaying
    population, kept and shifted elites, momentum and the best sample executed.  The
    defaults are the paper's except where a field says otherwise."""

    samples: int = 200
    """Population of the first iteration of a step. Chosen: Dec-CEM's solvers.cem.samples, so
    the two start every step from populations of the same size."""
    elites: int = 10
    """Best samples the Gaussian is refitted to (paper: 10)."""
    iterations: int = 3
    """Iterations per communication round (paper: 3 per step)."""
    decay: float = 1.25
    """gamma: each iteration's population is the previous one divided by this, and never
    below 2 x elites (paper: 1.25): the population follows the shrinking std."""
    keep_fraction: float = 0.3
    """xi: the fraction of the elites carried into the next iteration and, shifted by one
    step, into the next step's first iteration (paper: 0.3; all of them would collapse the
    variance of the first iteration)."""
    keep_elites: bool = True
    """Carry the best keep_fraction of an iteration's elites into the next (paper: on)."""
    shift_elites: bool = True
    """Carry the best keep_fraction of a step's final elites into the next step's first
    iteration, advanced by one step with a fresh last control (paper: on)."""
    momentum: float = 0.1
    """alpha: the refitted mean and std keep this weight of their previous values (paper: 0.1)."""
    beta: float = 2.0
    """Exponent of the noise's power spectrum 1/f^beta along the horizon (0: white).
    Chosen: the paper's range for low-frequency control is 2-3.5, and turn-rate and
    steering plans are low-frequency; 2 is brown noise."""
    init_std: float = 0.5
    """Standard deviation every step starts from, as a fraction of each control's
    half-range (paper: 0.5)."""
    add_mean: bool = True
    """Put the mean among the samples of every round's last iteration (paper: on, last
    iteration only), so the distribution broadcast has been scored."""
    action: str = "best"
    """Plan executed: 'best' (the best sample of the last iteration, paper) or 'mean' (the
    Gaussian's mean, as Dec-CEM's default)."""
    broadcast_std: float = 0.0
    """Floor of the std broadcast with the mean, as a fraction of each control's
    half-range (0: its own std, as every stored study ran).  A test of what an iCEM PA's
    narrow spread does to its escorts (docs/solvers.md)."""

    def __post_init__(self) -> None:
        _integer("solvers.icem.samples", self.samples, 2, 1_000_000)
        _integer("solvers.icem.elites", self.elites, 1, 100_000)
        if 2 * self.elites > self.samples:
            raise ConfigError(f"solvers.icem.samples must be at least 2 x elites = {2 * self.elites}, "
                              f"got {self.samples}")
        _integer("solvers.icem.iterations", self.iterations, 1, 10_000)
        _in_range("solvers.icem.decay", self.decay, 1, 100)
        _in_range("solvers.icem.keep_fraction", self.keep_fraction, 0, 1)
        _in_range("solvers.icem.momentum", self.momentum, 0, 1, hi_open=True)
        _in_range("solvers.icem.beta", self.beta, 0, 10)
        _in_range("solvers.icem.init_std", self.init_std, 0, 1e6, lo_open=True)
        for name in ("keep_elites", "shift_elites", "add_mean"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"solvers.icem.{name} must be true or false, got {_show(getattr(self, name))}")
        if self.action not in SAMPLER_ACTIONS:
            raise ConfigError(f"solvers.icem.action must be one of {SAMPLER_ACTIONS}, got {_show(self.action)}")
        _in_range("solvers.icem.broadcast_std", self.broadcast_std, 0, 1e6)


@dataclass(frozen=True)
class Mppi:
    """MPPI (solvers.mppi; Williams et al. 2017, as pytorch_mppi does it)."""

    samples: int = 200
    """Perturbed plans per iteration. Chosen with iterations: Dec-CEM's budget per round
    (solvers.cem.samples x iterations), so the solvers compare at one budget."""
    iterations: int = 5
    """Iterations per communication round, each from the plan the last one updated."""
    temperature: float = 1.0
    """lambda, in nats of reward: a sample 1 x lambda worse than the best weighs 1/e as
    much (pytorch_mppi's default 1; the rewards are log-probabilities)."""
    noise: float = 0.5
    """Standard deviation of the perturbations, as a fraction of each control's half-range.
    Chosen: solvers.cem.init_std, the spread Dec-CEM starts every step from."""
    control_cost: float = 1.0
    """Weight of the control-cost term lambda (U - neutral)^T Sigma^-1 eps in the cost, as
    a multiple of it: 1 is Williams et al.'s and pytorch_mppi's (the plan then tends to
    the mean of N(neutral, Sigma) reweighted by exp(reward / lambda), pulled towards the
    neutral control); 0 drops it (the weighted mean's fixed point is the reward's optimum);
    in between is Williams et al.'s later (1 - alpha)."""

    def __post_init__(self) -> None:
        _integer("solvers.mppi.samples", self.samples, 1, 1_000_000)
        _integer("solvers.mppi.iterations", self.iterations, 1, 10_000)
        _in_range("solvers.mppi.temperature", self.temperature, 0, 1e9, lo_open=True)
        _in_range("solvers.mppi.noise", self.noise, 0, 1e6, lo_open=True)
        _in_range("solvers.mppi.control_cost", self.control_cost, 0, 1e6)


@dataclass(frozen=True)
class PredictiveSampling:
    """Predictive sampling (solvers.predictive_sampling; MuJoCo MPC's default planner)."""

    samples: int = 200
    """Plans scored per iteration: the nominal and samples - 1 noisy copies. Chosen with
    iterations: Dec-CEM's budget per round (solvers.cem.samples x iterations)."""
    iterations: int = 5
    """Iterations per communication round, each from the best plan of the last."""
    noise: float = 0.1
    """Standard deviation of the copies' noise, as a fraction of each control's half-range
    (MuJoCo MPC's default sampling_exploration, 0.1 of the half-range)."""

    def __post_init__(self) -> None:
        _integer("solvers.predictive_sampling.samples", self.samples, 2, 1_000_000)
        _integer("solvers.predictive_sampling.iterations", self.iterations, 1, 10_000)
        _in_range("solvers.predictive_sampling.noise", self.noise, 0, 1e6, lo_open=True)


@dataclass(frozen=True)
class Solvers:
    """Every solver's own settings, one table each."""

    cem: Cem = field(default_factory=Cem)
    """[solvers.cem]: Dec-CEM, the paper's planner (the samples, elites and iterations of
    each robot's CEM)."""
    ipopt: Ipopt = field(default_factory=Ipopt)
    """[solvers.ipopt]: IPOPT MPC, the cem+ipopt polish and the centralised planner."""
    scp: Scp = field(default_factory=Scp)
    """[solvers.scp]: sequential convex programming."""
    ilqr: Ilqr = field(default_factory=Ilqr)
    """[solvers.ilqr]: control-limited iLQR / DDP."""
    cma_es: CmaEs = field(default_factory=CmaEs)
    """[solvers.cma_es]: CMA-ES."""
    icem: Icem = field(default_factory=Icem)
    """[solvers.icem]: iCEM."""
    mppi: Mppi = field(default_factory=Mppi)
    """[solvers.mppi]: MPPI."""
    predictive_sampling: PredictiveSampling = field(default_factory=PredictiveSampling)
    """[solvers.predictive_sampling]: predictive sampling."""

    def __post_init__(self) -> None:
        for name, cls in _SUBSECTIONS[Solvers].items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"solvers.{name} must be a table, got {_show(getattr(self, name))}")


@dataclass(frozen=True)
class Config:
    """Everything one episode needs."""

    method: str = "se"
    """Escort method: one of METHODS (paper Fig. 4 default: SE)."""
    escorts: int = 2
    """Number of escort agents (0 for blind; paper: 1-3)."""
    seed: int = 0
    """Seed of the environment, the sensor noise and every planner."""
    scenario: Scenario = field(default_factory=Scenario)
    """The world: map, objects, start, goal."""
    objects: Objects = field(default_factory=Objects)
    """How the true objects move (static: the paper)."""
    dynamics: Dynamics = field(default_factory=Dynamics)
    """The control period."""
    robots: Robots = field(default_factory=Robots)
    """Each role's motion model."""
    sensor: Sensor = field(default_factory=Sensor)
    """The escorts' range sensor."""
    belief: BeliefSettings = field(default_factory=BeliefSettings)
    """How looks update the belief."""
    task: Task = field(default_factory=Task)
    """The reach-avoid task and the episode's judging rules."""
    planner: Planner = field(default_factory=Planner)
    """The planning problem every solver is given (horizon, estimator, prediction, backend)."""
    comms: Comms = field(default_factory=Comms)
    """The communication channel (delay, loss, range, blackout)."""
    solvers: Solvers = field(default_factory=Solvers)
    """Every solver's own settings: [solvers.cem] (Dec-CEM), [solvers.ipopt], ..."""

    def __post_init__(self) -> None:
        for name, cls in _SECTIONS.items():
            if not isinstance(getattr(self, name), cls):
                raise ConfigError(f"{name} must be a {cls.__name__}, got {_show(getattr(self, name))}")
        steps = self.task.time_limit / self.dynamics.dt
        if steps > MAX_STEPS:
            raise ConfigError(f"task.time_limit must be at most {MAX_STEPS:g} steps of dynamics.dt = "
                              f"{self.dynamics.dt:g} s, got {self.task.time_limit:g} s ({steps:.3g} steps)")
        if self.method not in METHODS:
            raise ConfigError(f"method must be one of {METHODS}, got {_show(self.method)}")
        _integer("escorts", self.escorts, 0, 100)
        _integer("seed", self.seed, 0, MAX_SEED)
        if self.method == BLIND and self.escorts != 0:
            raise ConfigError(f"escorts must be 0 for method 'blind' (it has no escorts), got {self.escorts}")
        if self.method != BLIND and self.escorts == 0:
            raise ConfigError(f"escorts must be >= 1 for escort method {_show(self.method)}, got 0")
        self._check_motion()

    @property
    def moving_belief(self) -> bool:
        """Whether the belief is the motion-aware one (belief.motion, 'auto' resolved)."""
        motion = self.belief.motion
        return motion == "cv" or (motion == "auto" and self.objects.moving)

    def _check_motion(self) -> None:
        """The objects' motion against the rest: what a moving world or belief needs."""
        obj, sc = self.objects, self.scenario
        if obj.velocities is not None:
            if sc.objects is None:
                raise ConfigError("objects.velocities needs the objects themselves in scenario.objects")
            if len(obj.velocities) != len(sc.objects):
                raise ConfigError(f"objects.velocities must give one [vx, vy] per scenario.objects entry "
                                  f"({len(sc.objects)}), got {len(obj.velocities)}")
            if obj.motion != "cv":
                raise ConfigError(f"objects.velocities needs objects.motion = 'cv', got {_show(obj.motion)}")
        if obj.pursuers > sc.n_objects:
            raise ConfigError(f"objects.pursuers must be at most scenario.n_objects = {sc.n_objects}, "
                              f"got {obj.pursuers}")
        if (obj.motion == "pursuer" or obj.pursuers) and obj.v_p == 0:
            raise ConfigError("objects.v_p must be > 0 m/s for pursuers (a pursuer at 0 m/s never moves), got 0")
        if not self.moving_belief:
            return
        if obj.q <= 0:
            raise ConfigError("objects.q must be > 0 for the motion-aware belief (belief.motion = 'cv'): its "
                              "smoother inverts the predicted covariance, singular without process noise; "
                              f"got {obj.q:g}")
        why = "the motion-aware belief (belief.motion = 'cv') "
        if self.belief.negative_information:
            raise ConfigError(why + "does not support belief.negative_information: a miss makes each object's "
                              "4x4 position-velocity covariance anisotropic, and the 2x2 filter holds the "
                              "isotropic case only; use belief.motion = 'static' or negative_information = false")
        if self.planner.prediction == "detection":
            raise ConfigError(why + "does not support planner.prediction = 'detection': its corridor "
                              "terms assume a static object; use prediction = 'mean' or belief.motion = 'static'")
        if self.planner.estimator == "exact":
            raise ConfigError(why + "does not support planner.estimator = 'exact': it would integrate each "
                              "object's path over its 4D position-velocity Gaussian; use estimator = 'closed' "
                              "or belief.motion = 'static'")

    def replace(self, **changes: Any) -> Config:
        """A copy with top-level fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (JSON/TOML friendly), which run keys hash: every field, and the
        retired Dec-CEM settings at their one value (:data:`RETIRED_CEM`)."""
        data = dataclasses.asdict(self)
        data["solvers"]["cem"].update(RETIRED_CEM)
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Build from nested plain data; unknown keys are an error that names them, a
        retired setting at another value than its one (:data:`RETIRED_CEM`) names the tag."""
        if isinstance(data, dict):
            data = migrate(data, CEM_FIELDS, Robot.u_max)
        return _build(cls, data, "")


_SECTIONS = {"scenario": Scenario, "objects": Objects, "dynamics": Dynamics, "robots": Robots, "sensor": Sensor,
             "belief": BeliefSettings, "task": Task,
             "planner": Planner, "comms": Comms, "solvers": Solvers}
_SUBSECTIONS: dict[type, dict[str, type]] = {Robots: {"pa": Robot, "ea": Robot},
                                              Solvers: {"cem": Cem, "ipopt": Ipopt, "scp": Scp, "ilqr": Ilqr,
                                                        "cma_es": CmaEs, "icem": Icem, "mppi": Mppi,
                                                        "predictive_sampling": PredictiveSampling}}
"""Tables inside a section: [robots.pa] and [robots.ea], [solvers.ipopt], ..."""

CEM_FIELDS = tuple(f.name for f in dataclasses.fields(Cem))
"""Dec-CEM's settings, in [planner] before escortopt 0.2 and in [solvers.cem] since."""


def _build(cls, data: dict[str, Any], prefix: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a table, got {_show(data)}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown field(s) {', '.join(prefix + u for u in unknown)}; "
                          f"allowed: {', '.join(sorted(names))}")
    kwargs = {}
    for key, value in data.items():
        if key in _SECTIONS and cls is Config:
            kwargs[key] = _build(_SECTIONS[key], value, key + ".")
        elif key in _SUBSECTIONS.get(cls, {}):
            # a sub-table overrides the section's own default for it (the escorts' speed is 4)
            sub = _build(_SUBSECTIONS[cls][key], value, prefix + key + ".")  # checks that value is a table
            given = {f.name: getattr(sub, f.name) for f in dataclasses.fields(sub) if f.name in dict(value)}
            kwargs[key] = dataclasses.replace(getattr(cls(), key), **given)
        elif isinstance(value, list):
            kwargs[key] = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        else:
            kwargs[key] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:  # pragma: no cover - dataclass signature mismatch
        raise ConfigError(str(exc)) from None


def load_config(path: str | Path | None = None, **overrides: Any) -> Config:
    """Read a TOML file (optional) and apply top-level overrides (None values ignored).

    A file that names a retired Dec-CEM setting (:data:`RETIRED_CEM`) is refused with the
    git tag where it still runs."""
    data: dict[str, Any] = {}
    if path is not None:
        data = read_toml(path)
        refuse_retired(data)
    for key, value in overrides.items():
        if value is not None:
            data[key] = value
    if data.get("method") == BLIND and "escorts" not in data:
        data["escorts"] = 0
    return Config.from_dict(data)


def field_docs(cls) -> dict[str, str]:
    """The docstring written under each field of a params dataclass (read from source)."""
    import ast
    import inspect
    import textwrap

    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    definition = tree.body[0]
    assert isinstance(definition, ast.ClassDef)
    body = definition.body
    docs = {}
    for node, nxt in itertools.pairwise(body):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                and isinstance(nxt.value.value, str)):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, (tuple, list)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return repr(value)


def to_toml(cfg: Config | None = None) -> str:
    """The configuration as a commented TOML file (each field with its docstring)."""
    import textwrap

    cfg = Config() if cfg is None else cfg
    lines = ["# escortopt configuration: every field, with its meaning; edit and pass with --config", ""]

    def emit(obj) -> None:
        docs = field_docs(type(obj))
        for f in dataclasses.fields(obj):
            value = getattr(obj, f.name)
            if f.name in _SECTIONS and isinstance(obj, Config):
                continue
            for chunk in textwrap.wrap(docs.get(f.name, ""), 88):
                lines.append(f"# {chunk}")
            if value is None:
                lines.append(f"# {f.name} = (not set)")
            else:
                lines.append(f"{f.name} = {_toml_value(value)}")
            lines.append("")

    emit(cfg)
    for name in _SECTIONS:
        section = getattr(cfg, name)
        tables: list[tuple[str | None, Any]] = [(None, section)]
        if type(section) in _SUBSECTIONS:
            tables = [(s, getattr(section, s)) for s in _SUBSECTIONS[type(section)]]
        for sub, table in tables:
            lines.append(f"[{name}]" if sub is None else f"[{name}.{sub}]")
            emit(table)
    return "\n".join(lines)
