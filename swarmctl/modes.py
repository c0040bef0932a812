"""The ground station's mode book: names + parameters -> the field (T, t) agents fly, and the
activation time that makes every agent switch on the same control tick. Pure: no bus, no clock.

A mode is the velocity field v = T p + t in the body frame of the centred p* (docs/architecture.md),
an AffineField. The GCS publishes kappa * (T, t), where kappa is the swarm's overall speed (swarm
config `kappa`, optionally overridden per phase or by the `kappa` parameter): a common scaling keeps
S invariant. Names are resolved by the design document (`Design.mode_field`: the zero field
`form`, the formation file's modes, the presets, the named motions); the book adds kappa and
refuses what the swarm could not fly at its gain h.

`pose` is not a field but a closed loop (swarmctl/formation/pose.py): the GCS builds its
controller here (`ModeBook.pose_controller`) from the measured image and sends a new field at
least twice a second; every field it sends passes the same stability check as a named mode
(`ModeBook.field_problem`: off-shape stable at the flown h, and at the control period).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from swarmctl.errors import SwarmctlError
from swarmctl.formation.document import FORM, Design
from swarmctl.formation.errors import FormationError
from swarmctl.formation.motion import AffineField
from swarmctl.formation.pose import PoseController, PoseError, PoseTarget, PoseTolerance
from swarmctl.formation.spec import GainSpec

if TYPE_CHECKING:
    from swarmctl.config.swarm import SwarmConfig

__all__ = ["FORM", "POSE", "ModeBook", "ModeError", "PoseRefused", "activation_time",
           "flown_h", "parse_params"]

POSE = "pose"
# pose-control parameters of the loop itself, the rest name the target (PoseTarget.from_params)
POSE_LOOP = {"tau": 4.0, "tol_centre": 0.2, "tol_angle": 2.0, "tol_shape": 0.02}
POSE_PERIOD = 0.5  # s between two pose-control fields (the issue asks >= 2 Hz)
POSE_MAX_RATE = 0.3  # 1/s: bound of |T|_2 (how fast the image may turn or stretch)

RATE_HZ_MAX = 400.0  # the largest control.rate_hz a swarm config accepts (config/swarm.py)
USEFUL_DECAY = GainSpec().min_decay  # 1/s: the slowest convergence the design step aims for


class ModeError(SwarmctlError):
    """A mode request the GCS refuses (the swarm keeps its current mode)."""


class PoseRefused(ModeError):
    """A pose target the GCS cannot steer to; ``reason`` is PoseError's: reflection,
    degenerate or target."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def flown_h(config: SwarmConfig, design: Design) -> float:
    """The gain h the agents fly: the config's control.h, else the design's recommendation."""
    return float(config.control.h if config.control.h is not None else design.h)


def activation_time(now: float, period: float, margin: float) -> float:
    """Just before the first aligned control tick k * period at least `margin` s after `now`.

    Agents tick at k * period on the shared clock and switch on the first tick >= activate_at, so
    an aligned activate_at names one tick unambiguously; the margin (several periods + bus
    latency) makes the mode arrive everywhere before that tick.
    """
    if not period > 0 or margin < 0:
        raise ValueError("period must be > 0 and margin >= 0")
    k = math.ceil((now + margin) / period - 1e-9)
    # A hair before tick k, so float rounding can never push "first tick >= activate_at" to k+1.
    return k * period - 1e-3 * period


class ModeBook:
    """Resolves mode names and parameters against one design document (docs/design-json.md).

    With `h` (the gain the agents fly), `resolve` also refuses fields whose off-shape dynamics
    would not be stable at that h: such a mode would tear the formation apart; and
    `period_problem` says whether the agents' sampled loop keeps them stable at a control period.
    """

    def __init__(self, design: Design, kappa: float = 1.0, h: float | None = None) -> None:
        self.design = design
        self.kappa = float(kappa)
        self.flown_h = h

    @property
    def m(self) -> int:
        return self.design.dimension

    def names(self) -> list[str]:
        return self.design.mode_names()

    def predicted_velocities(self, field: AffineField, P: np.ndarray) -> np.ndarray:
        """Lmu(T, t) P: what the field commands at positions P (n x m) once on the shape."""
        return self.design.lmu(field) @ np.asarray(P, dtype=float)

    def resolve(self, name: str, params: Mapping[str, float] | None = None,
                kappa: float | None = None) -> AffineField:
        """The field kappa * (T, t) for `name` with `params`; ModeError if unknown or invalid."""
        params = dict(params or {})
        scale = self.kappa if kappa is None else float(kappa)
        if "kappa" in params:
            scale = float(params.pop("kappa"))
        if not math.isfinite(scale):
            raise ModeError(f"mode {name!r}: kappa must be a finite number, got {scale!r}")
        try:
            f = self.design.mode_field(name, params).scaled(scale)
        except FormationError as exc:
            raise ModeError(str(exc)) from None
        if self.flown_h is not None and name != FORM:
            a = self.design.off_shape_abscissa(f, self.flown_h)
            if a >= -1e-9:
                raise ModeError(
                    f"mode {name!r} with {_fmt(params, scale)} is unstable at the swarm's "
                    f"h = {self.flown_h:g} (off-shape abscissa {a:+.3g} >= 0): the formation "
                    "would lose its shape; lower its rate/omega/kappa or raise control.h")
        return f

    def field_problem(self, f: AffineField, period: float | None = None) -> str | None:
        """Why the agents could not fly the field `f` (unscaled) at the flown h, and at the
        control `period` if given; None if they can."""
        if self.flown_h is None:
            return None
        h = self.flown_h
        a = self.design.off_shape_abscissa(f, h)
        if a >= -1e-9:
            return f"unstable at h = {h:g} (off-shape abscissa {a:+.3g} >= 0)"
        if period is not None:
            p = self.design.max_period(f, h)
            if p < period:
                return (f"unstable at the control period {_duration(period)} (the largest "
                        f"stable one is {_duration(p)})")
        return None

    def pose_controller(self, params: Mapping[str, float], A: np.ndarray, b: np.ndarray, *,
                        max_speed: float, min_scale: float,
                        period: float | None = None) -> PoseController:
        """The closed loop of mode `pose` towards the target `params` names (x, y[, z],
        heading[, pitch, roll] in degrees, scale, aspect, shear...; defaults from the measured
        image (A, b)), with the loop's own `tau` [s] and tolerances `tol_centre` [m],
        `tol_angle` [deg], `tol_shape` (relative). Each field it returns is slowed until
        :meth:`field_problem` finds nothing. PoseRefused names why not."""
        params = dict(params)
        loop = {k: float(params.pop(k, v)) for k, v in POSE_LOOP.items()}
        try:
            target = PoseTarget.from_params(params, A, b)
            tol = PoseTolerance(loop["tol_centre"], math.radians(loop["tol_angle"]),
                                loop["tol_shape"])
            return PoseController(
                np.asarray(self.design.reference, dtype=float), target, tau=loop["tau"],
                max_speed=max_speed, max_rate=POSE_MAX_RATE, min_scale=min_scale,
                tolerance=tol,
                stable=lambda T, t: self.field_problem(AffineField(T, t), period) is None)
        except PoseError as exc:
            raise PoseRefused(exc.reason, f"mode 'pose' refused ({exc.reason}): {exc}"
                              ) from None

    def check_pose(self, params: Mapping[str, float], scale: float) -> None:
        """Refuse pose parameters no image could fly (unknown names, bad values), before any
        take-off: the target is built against the nominal image scale x I at the origin."""
        m = self.m
        self.pose_controller(params, scale * np.eye(m), np.zeros(m), max_speed=1.0,
                             min_scale=0.0)

    def period_problem(self, fields: Mapping[str, AffineField], period: float,
                       h_setting: str = "control.h", rate_setting: str = "control.rate_hz"
                       ) -> str | None:
        """None if every field keeps the shape when the agents apply it every `period` seconds
        at the flown h (zero-order hold: |1 + period lambda| < 1 off-shape), else what is wrong,
        with the numbers, and which fixes apply. `h_setting`/`rate_setting` name the settings
        the user can change."""
        if self.flown_h is None or not fields:
            return None
        h = self.flown_h
        limits = {name: self.design.max_period(f, h) for name, f in fields.items()}
        worst = min(limits, key=lambda k: limits[k])
        p = limits[worst]
        if p >= period:
            return None
        what = (f"the largest stable control period is {_duration(p)} (mode {worst!r} at "
                f"h = {h:.3g}), shorter than the control period {_duration(period)} "
                f"({1.0 / period:g} Hz): every agent's discrete-time loop would diverge")
        return f"{what}; {self._period_fixes(fields, period, p, h_setting, rate_setting)}"

    def _period_fixes(self, fields: Mapping[str, AffineField], period: float, p: float,
                      h_setting: str, rate_setting: str) -> str:
        """Which of the fixes apply: a faster rate, a lower h, slower modes, a better stress."""
        h, design = self.flown_h, self.design
        assert h is not None
        fixes = []
        if p >= 1.0 / RATE_HZ_MAX:
            fixes.append(f"raise {rate_setting} to at least {math.ceil(1.0 / p):d} Hz")
        else:
            fixes.append(f"a faster control rate is no fix ({_duration(p)} would need "
                         f"{1.0 / p:.3g} Hz; {rate_setting} is at most {RATE_HZ_MAX:g})")
        # The gain part of the off-shape eigenvalues grows with h and their period limit
        # shrinks as 1/h. A lower h is a fix if, at the h that gives this period, every mode is
        # still stable (with the design's margin of 2 over its critical gain) and converges at
        # a useful rate.
        lower = h * p / period / 1.1
        need = max(design.h_critical(f) for f in fields.values())
        decay = -max(design.off_shape_abscissa(f, lower) for f in fields.values())
        if lower >= 2.0 * need and decay >= USEFUL_DECAY and all(
                design.max_period(f, lower) >= period for f in fields.values()):
            fixes.append(f"set {h_setting} to {lower:.3g} or less (the modes need h > "
                         f"{need:.3g}; the shape then converges at {decay:.3g}/s)")
            return "; ".join(fixes)
        fixes.append(f"a lower h is no fix (at h = {lower:.3g} the shape would converge at "
                     f"{decay:.2g}/s)" if decay < USEFUL_DECAY else
                     f"a lower h is no fix (the modes need h > {need:.3g})")
        # Slower modes need a lower h, down to the h at which the shape itself (the zero
        # field) still converges at a useful rate: they are a fix if that h flies this period.
        zero = AffineField.zero(design.dimension)
        h_hold = design.h_for_decay(zero, USEFUL_DECAY)
        p_hold = design.max_period(zero, h_hold) if math.isfinite(h_hold) else 0.0
        if p_hold >= period:
            fixes.append(f"slower modes (a lower kappa, rate or omega) need a lower h: down to "
                         f"h = {h_hold:.3g}, where the period limit is {_duration(p_hold)}")
        else:
            fixes.append(f"slower modes are no fix (holding the shape alone needs h = "
                         f"{h_hold:.3g} to converge at {USEFUL_DECAY:g}/s, and then the period "
                         f"limit is {_duration(p_hold)})")
        fixes.append(f"more edges or a better-conditioned reference shape: the stress margin is "
                     f"{design.stress.margin:.3g}, and the h a convergence rate needs grows as "
                     f"1/margin")
        return "; ".join(fixes)


def _duration(seconds: float) -> str:
    if seconds < 1e-3:
        return f"{seconds * 1e6:.3g} µs"
    if seconds < 1.0:
        return f"{seconds * 1e3:.3g} ms"
    return f"{seconds:.3g} s"


def _fmt(params: Mapping[str, float], kappa: float) -> str:
    items = [f"{k}={v:g}" for k, v in params.items()] + [f"kappa={kappa:g}"]
    return ", ".join(items)


def parse_params(items: list[str]) -> dict[str, float]:
    """`swarmctl mode NAME key=value ...` -> {key: float}; ModeError names the bad item."""
    out: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ModeError(f"parameter {item!r} is not key=value (e.g. omega=0.3 agent=2)")
        try:
            out[key] = float(value)
        except ValueError:
            raise ModeError(f"parameter {key}={value!r} is not a number") from None
        if not math.isfinite(out[key]):
            raise ModeError(f"parameter {key}={value!r} is not finite")
    return out
