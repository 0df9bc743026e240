"""All parameters of the coordinated escort problem, in one place.

Frozen dataclasses, one per concern, gathered in :class:`Config`:

* :class:`Scenario` -- the world: map, objects, start, goal (paper values).
* :class:`Objects`  -- how the true objects move (``[objects]``: static, the paper; cv; ou; pursuers).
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
from typing import Any, ClassVar

from .config_errors import SHOWN_ITEMS as SHOWN_ITEMS
from .config_errors import ConfigError
from .config_errors import show as _show
from .config_files import MAX_CONFIG_BYTES as MAX_CONFIG_BYTES
from .config_files import file_kind, read_toml
from .config_files import read_config_text as read_config_text
from .methods import BLIND, METHODS, ROLES
from .migrations import RETIRED_CEM, STORED_SOLVERS, TEAM_SPREADS, migrate, refuse_retired
from .migrations import RETIRED_TAG as RETIRED_TAG
from .migrations import retired as retired
from .motion_checks import MIN_Q as MIN_Q
from .motion_checks import check_credit, check_motion
from .settings import Choice, Flag, Integer, Positive, Real, Settings, check_fields, setting, solver_settings
from .settings import finite as _finite
from .settings import in_range as _in_range
from .settings import integer as _integer
from .settings import point as _point

MAX_STEPS = 1e6
"""Most steps an episode may have (task.time_limit / dynamics.dt)."""

MAX_SEED = 2**63 - 1
"""The largest seed (``seed``, ``escortopt run --seed``; a study's ``--base-seed``)."""


# ---------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class Scenario(Settings):
    """The world the robots move in (all lengths in metres)."""

    SECTION: ClassVar[str] = "scenario"

    map_size: float = setting(100.0, Real(0, 1e5, lo_open=True))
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
    n_principals: int = setting(1, Integer(1, 100))
    """Number of principal agents (paper: 1)."""
    principal_spacing: float = 5.0
    """With several PAs, PA j starts and ends offset by j*spacing in y (centred); a
    choice so that several PAs are distinct tasks."""
    prior_variance: float = setting(25.0, Real(1e-9, 1e6))
    """Prior variance of each object's position per axis, m^2 (paper: 25)."""
    # beyond its bounds the information form under- or overflows in double precision

    def check(self) -> None:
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
        _in_range("scenario.principal_spacing", self.principal_spacing, 0, self.map_size)  # after the points
        half = (self.n_principals - 1) / 2 * self.principal_spacing
        for name in ("start", "goal"):
            y = getattr(self, name)[1]
            if not 0 <= y - half <= y + half <= self.map_size:
                raise ConfigError(f"scenario.principal_spacing must keep all {self.n_principals} principals' "
                                  f"{name}s inside the map (y {y} +- {half}), got {self.principal_spacing}")


OBJECT_MOTIONS = ("static", "cv", "pursuer", "ou")
MAX_OBJECT_SPEED = 100.0
"""m/s: beyond it an object crosses the 100 m map in a second."""


@dataclass(frozen=True)
class Objects(Settings):
    """How the true objects move (docs/model.md, Moving objects; beyond the paper, whose objects stand still).

    At the map's edge an object is reflected: a coordinate that would leave
    [0, map_size] is mirrored back and that velocity component reversed, once per edge
    crossed however long the step (the filter does the same to its predicted means with
    belief.edge_reflection; it is rare for the speeds studied: an object starting in the
    object region needs 20 m to reach the edge)."""

    SECTION: ClassVar[str] = "objects"

    motion: str = setting("static", Choice(OBJECT_MOTIONS))
    """'static' (the paper), 'cv' (nearly constant velocity: initial speed ~ U[0, v_obj],
    heading uniform, velocity perturbed by white acceleration of spectral density q),
    'pursuer' (every object heads for the nearest active PA at v_p) or 'ou' (integrated
    Ornstein-Uhlenbeck: the velocity relaxes towards 0 over tau while noise keeps its RMS
    speed at v_rms; each object starts from that stationary velocity)."""
    v_obj: float = setting(1.0, Real(0, MAX_OBJECT_SPEED))
    """Upper bound of a 'cv' object's initial speed, m/s, drawn from U[0, v_obj] with a
    uniform heading (half the PA's 2 m/s: an object that can keep pace with the escorts'
    sweep but not with the PA).  Not a cap: q lets the velocity drift beyond it.  Also sets
    the 'cv' belief's prior velocity variance, v_obj^2 / 6 per axis."""
    q: float = 0.01
    """White-acceleration spectral density of 'cv' objects, m^2/s^3 (the 'cv' belief's own
    model, docs/model.md, Moving objects): the velocity wanders by sqrt(q t),
    0.6 m/s over a 40 s episode, comparable with v_obj.  0, or in [1e-12, 100] (below
    1e-12 no velocity wanders even 1 mm/s)."""
    tau: float = setting(10.0, Real(0.1, 1e4))
    """Correlation time of an 'ou' object's velocity, s (a = 1 / tau: dv = -v dt / tau +
    sqrt(q) dW per axis, q = v_rms^2 / tau); also the 'ou' belief's.  10 s, a quarter of
    the 40 s crossing: over it the velocity's correlation falls to 1/e."""
    v_rms: float = setting(1.0, Real(0, MAX_OBJECT_SPEED))
    """RMS speed of an 'ou' object's stationary velocity, m/s (variance v_rms^2 / 2 per
    axis, what each 'ou' object starts from and the 'ou' belief's velocity prior); 1 m/s,
    as v_obj."""
    pursuers: int = setting(0, Integer(0, 100_000))
    """How many of the objects (the first ones) are pursuers whatever ``motion`` says: 2
    with motion 'cv' gives 2 pursuers among cv objects."""
    v_p: float = setting(1.0, Real(0, MAX_OBJECT_SPEED))
    """A pursuer's speed, m/s (half the PA's: it cannot catch the PA from behind but can
    cut it off)."""
    velocities: tuple[tuple[float, float], ...] | None = None
    """Initial velocities (N, 2), m/s, of the objects given in scenario.objects (motion
    'cv'); None draws them from the seed."""

    def check(self) -> None:
        if _finite("objects.q", self.q) != 0 and not MIN_Q <= self.q <= 100:
            raise ConfigError(f"objects.q must be 0 or in [{MIN_Q:g}, 100] m^2/s^3, got {_show(self.q)}")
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
class Dynamics(Settings):
    """The control period every robot shares (each robot's motion model is in [robots])."""

    SECTION: ClassVar[str] = "dynamics"

    dt: float = setting(1.0, Real(1e-6, 10))
    """Control period, s. Chosen: the PA moves 2 m per step, below the 3 m object radius,
    so a step cannot jump over an object; 40 s crossing = 40 plans per episode."""



ROBOT_MODELS = ("unicycle", "bicycle", "casadi")


@dataclass(frozen=True)
class Robot:
    """One role's motion model (escortopt.robots) and its parameters.  Only the fields of
    the chosen ``model`` are used; every field is validated."""

    model: str = setting("unicycle", Choice(ROBOT_MODELS))
    """'unicycle' (the paper's: fixed speed, turn rate), 'bicycle' (kinematic bicycle,
    centre-of-gravity form: acceleration and steering angle) or 'casadi' (your own robot,
    a CasADi step function saved to ``step_file``)."""
    speed: float = setting(2.0, Real(0, 1e3, lo_open=True))
    """Unicycle: forward speed, m/s (paper: PA 2, EA 4)."""
    u_max: float = setting(0.6, Real(0, 10, lo_open=True))
    """Unicycle: turn-rate bound, rad/s. Chosen: PA turning radius 3.3 m, tight enough to
    weave between objects 5-10 m apart, wide enough that the goal radius (5 m) is
    reachable."""
    l_f: float = setting(0.8, Real(0, 100, lo_open=True))
    """Bicycle: centre of gravity to front axle, m. Chosen with l_r: a 1.6 m wheelbase (a
    small car-like robot) whose tightest turn at delta_max is the unicycle PA's 3.3 m."""
    l_r: float = setting(0.8, Real(0, 100, lo_open=True))
    """Bicycle: centre of gravity to rear axle, m (centred: beta = atan(tan(delta) / 2))."""
    delta_max: float = setting(0.46, Real(0, 1.5, lo_open=True))
    """Bicycle: steering-angle bound, rad. Chosen inside the field's usual 0.4-0.5 rad so
    that the turning radius l_r / sin(beta_max) is 3.33 m, the unicycle PA's v / u_max."""
    a_min: float = setting(-3.0, Real(-1e3, 0, hi_open=True))
    """Bicycle: strongest braking, m/s^2 (the field's usual MPC bound): a stop from 2 m/s
    takes 0.67 s and 0.67 m."""
    a_max: float = setting(2.0, Real(0, 1e3, lo_open=True))
    """Bicycle: strongest acceleration, m/s^2 (the field's usual bound): 0 to 2 m/s in
    one step."""
    v_max: float = setting(2.0, Real(0, 1e3, lo_open=True))
    """Bicycle: top speed, m/s. Chosen: the unicycle's speed of the role (PA 2, EA 4), so
    a bicycle can go as fast as the paper's robot and also slower."""
    v_start: float = setting(2.0, Real(0, "v_max"))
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
    substeps: int = setting(20, Integer(1, 10_000))
    """casadi: sub-steps per step of the collision check (its path is known only there)."""

    def validate(self, name: str) -> None:
        """Check every field; ``name`` is the section ('robots.pa', ...) for the messages."""
        check_fields(self, name)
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
class Sensor(Settings):
    """Escort range sensor: y = o + eps, eps ~ N(0, noise_std^2 I), if |o - x| < range
    (and the object is detected, with probability detection_probability)."""

    SECTION: ClassVar[str] = "sensor"

    range: float = setting(10.0, Real(0, 1e5, lo_open=True))
    """Sensing range R_S, m. Chosen: a 20 m swath, so 1-3 escorts cover a useful but not
    complete part of the 60 x 60 m object region in the PA's 40 s crossing."""
    noise_std: float = setting(1.0, Real(1e-6, 1e6))
    """Measurement noise standard deviation sigma, m. Chosen: one measurement cuts the
    prior variance from 25 to 0.96 m^2, below the object radius squared."""
    detection_probability: float = setting(1.0, Real(0, 1, lo_open=True))
    """p_D: probability that an object within range is detected at a step, independently
    per escort and step (paper: 1, every object in range is measured).  The paper's
    prediction (planner.prediction = 'mean') assumes 1; 'detection' and
    belief.negative_information use it."""



BELIEF_MOTIONS = ("auto", "static", "cv", "ou")


@dataclass(frozen=True)
class BeliefSettings(Settings):
    """How the belief is updated (beyond the paper's additive information update)."""

    SECTION: ClassVar[str] = "belief"

    negative_information: bool = setting(False, Flag())
    """A look that finds nothing updates the belief of every object it missed, by moment
    matching (docs/model.md, Escorts that search; escortopt.belief.Belief.observe); the beliefs are then full 2 x 2
    covariances.  Off: the paper's update, where a miss changes nothing."""

    motion: str = setting("auto", Choice(BELIEF_MOTIONS))
    """The belief's motion model (docs/model.md, Moving objects): 'static' (the paper: an object stays where it
    is believed to be), 'cv' (a constant-velocity Kalman filter per object with the
    objects' q and a velocity prior of variance objects.v_obj^2 / 6), 'ou' (an integrated
    Ornstein-Uhlenbeck Kalman filter with objects.tau and objects.v_rms, velocity prior the
    stationary v_rms^2 / 2 per axis) or 'auto' ('ou' for 'ou' objects, else 'cv' when the
    objects move, else 'static').  'static' in a moving world is the baseline that shows
    what modelling motion is worth; 'ou' on objects that are not 'ou' (or 'cv' on 'ou'
    objects) is a mismatched model, tau and v_rms then the filter's own assumption."""
    edge_reflection: bool = setting(False, Flag())
    """The motion-aware belief reflects a predicted mean at the map's edge as the truth is
    reflected: a coordinate that leaves [0, map_size] is mirrored back and that component of
    the velocity mean reversed; the covariance is kept.  Off: the means may leave the map.
    No effect on a static belief."""



@dataclass(frozen=True)
class Task(Settings):
    """The reach-avoid task (planning model) and the episode's judging rules."""

    SECTION: ClassVar[str] = "task"

    p_obstacle: float = setting(0.95, Real(0, 1, hi_open=True))
    """P_O, peak probability that passing over an object's centre fails. Chosen below 1 so
    log P_avoid stays finite."""
    object_radius: float = setting(3.0, Real(1e-3, 1e5))
    """r_O, length scale of the avoid term, m. Chosen: 1.5x the collision radius, so the
    planner keeps a margin."""
    reach_scale: float = setting(25.0, Real(1e-3, 1e5))
    """r_D, length scale of the reach term, m. Chosen: 25 m keeps the reach gradient
    strong against 20 avoid terms (with 20 m a prototype PA stalled)."""
    collision_radius: float = setting(2.0, Real(0, 1e5, lo_open=True))
    """A PA whose path passes within this distance of a TRUE object has collided, m."""
    goal_radius: float = setting(5.0, Real(0, 1e5, lo_open=True))
    """A PA whose path passes within this distance of its goal has reached it, m. Chosen
    above the PA turning radius (3.3 m) so it cannot orbit the goal."""
    time_limit: float = setting(100.0, Real(0, 1e6, lo_open=True))
    """Episode time limit, s. Chosen: 2.5x the 40 s straight crossing."""



@dataclass(frozen=True)
class Comms(Settings):
    """The communication channel between robots (escortopt.comms): what is delivered, when.

    Every message (a planner's distribution, an escort's measurements) is broadcast; the
    channel delivers it to each other robot separately, after ``delay`` exchanges, unless
    it is lost for that receiver.  An exchange is the end of a planning round, or the
    measurement exchange that starts every step.  The defaults are the paper's
    synchronous, lossless channel.
    """

    SECTION: ClassVar[str] = "comms"

    delay: int = setting(0, Integer(0, 10_000))
    """Exchanges a message waits before delivery (0: at the end of the round it was sent in)."""
    loss: float = setting(0.0, Real(0, 1))
    """Independent probability that a message is lost for one receiver."""
    range: float | None = setting(None, Positive(optional=True))
    """Comms range, m: beyond it a message is also lost with probability
    1 - exp(-(distance - range) / range_scale). None: unlimited."""
    range_scale: float = setting(10.0, Positive())
    """Length over which the loss beyond the comms range grows, m."""
    blackout: bool = setting(False, Flag())
    """No message is ever delivered (every robot plans alone on its own measurements)."""


    @property
    def perfect(self) -> bool:
        """True for the synchronous, lossless channel."""
        return self == Comms()


ESTIMATORS = ("closed", "exact")
BACKENDS = ("numba", "numpy")
PREDICTIONS = ("mean", "detection")
LOOK_CREDITS = ("smoothed", "causal")


@dataclass(frozen=True)
class Planner(Settings):
    """The planning problem every solver is given, and the team's rounds: the horizon, the
    avoid-probability estimator, the escorts' prediction, the samplers' backend and the
    spreads the whole team shares.  Dec-CEM's own settings are [solvers.cem] (before
    escortopt 0.2 they were here, and a config that puts them here is still read, as is one
    that puts init_std and min_std in [solvers.cem]: :mod:`escortopt.migrations`)."""

    SECTION: ClassVar[str] = "planner"

    horizon: int = setting(20, Integer(1, 1000))
    """T, planning horizon in steps (20 s at dt = 1: half the crossing)."""
    rounds: int = setting(2, Integer(1, 10_000))
    """Communication rounds per replanning step (with Dec-CEM's 5 iterations: 10 CEM
    iterations per step); two rounds let each escort react once to the PA's refined
    distribution."""
    estimator: str = setting("closed", Choice(ESTIMATORS))
    """Avoid-probability estimator the planners use: 'closed' (paper, product of
    per-step expectations) or 'exact' (Gauss-Hermite over each object's position)."""
    quadrature_points: int = setting(6, Integer(1, 40))
    """Gauss-Hermite points per axis for the exact estimator (6 x 6 = 36 nodes)."""
    backend: str = setting("numba", Choice(BACKENDS))
    """Sampler hot path: 'numba' (compiled kernels, escortopt.kernels; prunes avoid terms
    below exp(-40)) or 'numpy' (the vectorised reference). Same rewards to 1e-9."""
    prediction: str = setting("mean", Choice(PREDICTIONS))
    """How the escorts predict what their planned looks will measure: 'mean' (the paper: a
    pose within range of the belief mean counts one measurement) or 'detection' (the
    probability that the object is within range, looks along a path correlated, and the
    expected variance over detect and miss: escortopt.prediction)."""
    init_std: float = setting(0.5, Real(0, 1e6, lo_open=True))
    """sigma_0, the spread of every control a robot starts a step from and is assumed to
    have until it is heard from, as a fraction of the control's half-range (0.5: 0.3 rad/s
    for the unicycle's turn rate in +-0.6): Dec-CEM's initial standard deviation, CMA-ES's
    initial step, the IPOPT restarts' draws."""
    min_std: float = setting(0.01 / 0.6, Real(0, 1e6, lo_open=True))
    """The floor of every spread a robot broadcasts, as a fraction of each control's
    half-range (1/60: 0.01 rad/s for the unicycle's turn rate): the gradient solvers
    broadcast at least it; Dec-CEM stops when its mean standard deviation falls below it,
    and half of it floors every standard deviation so the distribution never collapses."""
    look_credit: str = setting("smoothed", Choice(LOOK_CREDITS))
    """The PA steps SI, SE and MI-UCB credit a look for (docs/model.md, When information arrives):
    'smoothed' (the paper's: every step) or 'causal' (steps >= its own + look_lead)."""
    look_lead: int = setting(0, Integer(0, lambda p: p.horizon - 1))
    """l, steps a causal look comes before the PA step it is credited for: 0 to horizon - 1."""
    pa_counts_on_escorts: bool = setting(False, Flag())
    """The PA's avoid term at step t uses the causal variance its escorts' planned looks leave
    by then, not the open-loop prediction (needs look_credit = 'causal')."""
    look_hedge: float = setting(0.0, Real(0, 1))
    """The share of an escort's plans that must make a look for the PA to count on it (0: all)."""

    def check(self) -> None:
        if self.pa_counts_on_escorts and self.look_credit != "causal":
            raise ConfigError("planner.pa_counts_on_escorts needs planner.look_credit = 'causal' (the PA counts "
                              f"on the looks' causal variance), got look_credit = {_show(self.look_credit)}")
        if self.look_hedge > 0 and not self.pa_counts_on_escorts:
            raise ConfigError("planner.look_hedge needs planner.pa_counts_on_escorts = true (it hedges the "
                              f"looks the PA counts on), got look_hedge = {_show(self.look_hedge)}")



class Solvers:
    """Every solver's own settings, one table each: ``[solvers.<name>]`` for every solver
    registered in :mod:`escortopt.settings` (Dec-CEM's ``cem``, ``ipopt``, ``scp``, ``ilqr``,
    ``cma_es``, ``icem``, ``mppi``, ``predictive_sampling``, and any of your own).  A table
    not given takes its defaults.  Frozen: :meth:`replace` makes a changed copy; a table is
    read as an attribute (``config.solvers.ilqr``)."""

    __slots__ = ("_tables",)
    _tables: dict[str, Any]

    def __init__(self, **tables: Any) -> None:
        known = _solver_tables()
        unknown = sorted(set(tables) - set(known))
        if unknown:
            raise ConfigError(f"unknown field(s) {', '.join('solvers.' + u for u in unknown)}; "
                              f"allowed: {', '.join(sorted(known))}")
        for name, value in tables.items():
            if not isinstance(value, known[name]):
                raise ConfigError(f"solvers.{name} must be a table, got {_show(value)}")
        object.__setattr__(self, "_tables", {name: tables[name] if name in tables else cls()
                                             for name, cls in known.items()})

    def __getattr__(self, name: str) -> Any:
        try:
            return object.__getattribute__(self, "_tables")[name]
        except KeyError:
            raise AttributeError(f"no solver settings [solvers.{name}]; registered: "
                                 f"{', '.join(self._tables)}") from None

    def __setattr__(self, name: str, value: Any) -> None:
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}")

    def __reduce__(self):
        return (_solvers_from, (dict(self._tables),))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Solvers) and self._tables == other._tables

    def __hash__(self) -> int:
        return hash(tuple(self._tables.items()))

    def __repr__(self) -> str:
        return "Solvers(" + ", ".join(f"{k}={v!r}" for k, v in self._tables.items()) + ")"

    def items(self) -> list[tuple[str, Any]]:
        """(name, table) of every solver, in ``escortopt config``'s order."""
        return list(self._tables.items())

    def replace(self, **changes: Any) -> Solvers:
        """A copy with the named tables replaced (``solvers.replace(ilqr=...)``)."""
        return Solvers(**{**self._tables, **changes})

    def to_dict(self) -> dict[str, Any]:
        """Plain data: the tables every stored run's configuration holds
        (:data:`~escortopt.migrations.STORED_SOLVERS`), and any other solver's where it
        differs from its defaults, so a run's key does not depend on which other solvers are
        installed."""
        return {name: dataclasses.asdict(table) for name, table in self._tables.items()
                if name in STORED_SOLVERS or table != type(table)()}


def _solvers_from(tables: dict[str, Any]) -> Solvers:
    """A :class:`Solvers` of exactly these tables (unpickling: the receiving process need not
    have registered the same solvers)."""
    obj = object.__new__(Solvers)
    object.__setattr__(obj, "_tables", tables)
    return obj


def _solver_tables() -> dict[str, type]:
    """The registered solvers' settings classes, in ``escortopt config``'s order: the stored
    tables first, the rest as registered."""
    known = solver_settings()
    order = [n for n in STORED_SOLVERS if n in known] + [n for n in known if n not in STORED_SOLVERS]
    return {n: known[n] for n in order}


KEYED_WHEN_SET: dict[str, tuple[str, ...]] = {"objects": ("tau", "v_rms"), "belief": ("edge_reflection",), "planner": (
    "look_credit", "look_lead", "pa_counts_on_escorts", "look_hedge")}
"""Fields, per section, that a configuration's plain data (:meth:`Config.to_dict`, which
run keys hash) holds only where they differ from their defaults: settings newer than
stored runs, at whose defaults a run is the one it was, so every stored run keeps its key."""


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
        check_motion(self)
        check_credit(self)

    @property
    def moving_belief(self) -> bool:
        """Whether the belief is the motion-aware one (belief.motion, 'auto' resolved)."""
        return self.belief_motion != "static"

    @property
    def belief_motion(self) -> str:
        """belief.motion with 'auto' resolved: 'ou' for 'ou' objects, 'cv' for other moving
        objects, else 'static'."""
        motion = self.belief.motion
        if motion != "auto":
            return motion
        if self.objects.motion == "ou":
            return "ou"
        return "cv" if self.objects.moving else "static"

    def replace(self, **changes: Any) -> Config:
        """A copy with top-level fields replaced (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (JSON/TOML friendly), which run keys hash: every field, the
        retired Dec-CEM settings at their one value (:data:`RETIRED_CEM`), and the team's
        spreads where every stored run has them, in solvers.cem (:data:`TEAM_SPREADS`);
        the fields of :data:`KEYED_WHEN_SET` only where they differ from their defaults."""
        data = dataclasses.asdict(self)
        for section, names in KEYED_WHEN_SET.items():
            default = _SECTIONS[section]()
            for name in names:
                if getattr(getattr(self, section), name) == getattr(default, name):
                    del data[section][name]
        data["solvers"] = self.solvers.to_dict()
        spreads = {name: data["planner"].pop(name) for name in TEAM_SPREADS}
        data["solvers"].setdefault("cem", {}).update({**spreads, **RETIRED_CEM})
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Config:
        """Build from nested plain data; unknown keys are an error that names them, a
        retired setting at another value than its one (:data:`RETIRED_CEM`) names the tag."""
        if isinstance(data, dict):
            data = migrate(data, cem_fields(), Robot.u_max)
        return _build(cls, data, "")


_SECTIONS = {"scenario": Scenario, "objects": Objects, "dynamics": Dynamics, "robots": Robots, "sensor": Sensor,
             "belief": BeliefSettings, "task": Task,
             "planner": Planner, "comms": Comms, "solvers": Solvers}
_SUBSECTIONS: dict[type, dict[str, type]] = {Robots: {"pa": Robot, "ea": Robot}}
"""Tables inside a section: [robots.pa] and [robots.ea] (and every registered [solvers.<name>],
:class:`Solvers`)."""

def cem_fields() -> tuple[str, ...]:
    """Dec-CEM's settings (the fields of the registered ``[solvers.cem]``), in [planner]
    before escortopt 0.2 and in [solvers.cem] since."""
    cem = solver_settings().get("cem")
    return tuple(f.name for f in dataclasses.fields(cem)) if cem is not None else ()


def _build(cls, data: dict[str, Any], prefix: str):
    if not isinstance(data, dict):
        raise ConfigError(f"{prefix.rstrip('.') or 'config'} must be a table, got {_show(data)}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"unknown field(s) {', '.join(prefix + u for u in unknown)}; "
                          f"allowed: {', '.join(sorted(names))}")
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key == "solvers" and cls is Config:
            kwargs[key] = _build_solvers(value)
        elif key in _SECTIONS and cls is Config:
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


def _build_solvers(data: Any) -> Solvers:
    """[solvers] from plain data: each named table built over its registered defaults."""
    if not isinstance(data, dict):
        raise ConfigError(f"solvers must be a table, got {_show(data)}")
    known = _solver_tables()
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"unknown field(s) {', '.join('solvers.' + u for u in unknown)}; "
                          f"allowed: {', '.join(sorted(known))}")
    return Solvers(**{name: _build(known[name], value, f"solvers.{name}.") for name, value in data.items()})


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
        if isinstance(section, Solvers):
            tables = list(section.items())
        elif type(section) in _SUBSECTIONS:
            tables = [(s, getattr(section, s)) for s in _SUBSECTIONS[type(section)]]
        for sub, table in tables:
            lines.append(f"[{name}]" if sub is None else f"[{name}.{sub}]")
            emit(table)
    return "\n".join(lines)
