"""Formation pose control: steer the measured affine image (A, b) to a target pose with an affine
velocity field (T, t), closing the loop that the paper leaves open. Pure: no bus, no clock.

Conventions (docs/architecture.md, paper-notes §5): a mode is the field v = T p + t in the body
frame of the centred reference p*_c, and on the shape set the image p_i = A p*_c,i + b moves as

    dA/dt = A T,    db/dt = A t          (agent i flies A (T p*_c,i + t)).

The control law works on the polar decomposition A = R P (R orthogonal, P symmetric positive
definite: R is the formation's orientation, P its stretch in the reference's own axes); the
target is A_g = R_g P_g with centre b_g. With L = log(R^T R_g) (a skew matrix: the rotation still
to turn, in the body frame) and a time constant tau,

    dR/dt = R L / tau,   dP/dt = (P_g - P) / tau,   db/dt = (b_g - b) / tau,

i.e. T = (P^-1 L P + P^-1 P_g - I) / tau and t = A^-1 (b_g - b) / tau. In closed loop the
rotation error decays along the geodesic (log(R^T R_g) shrinks by e^{-t/tau} without turning),
P moves on the straight segment to P_g (so it stays positive definite) and b on the straight
line to b_g. Saturation multiplies the whole field by one factor c in (0, 1] (agents' speed
<= v_max, |T|_2 <= max_rate, optional stability check): the same paths, just slower, so
saturation never changes where the image goes.

Why not T = log(A^-1 A_g) / tau directly: a real logarithm of A^-1 A_g need not exist even
when the target is reachable (a half turn with a stretch, e.g. A^-1 A_g = diag(-2, -1/2), has
none), and the principal one mixes rotation and stretch so that saturating it distorts the
path. The polar split always has a real logarithm (of a rotation) and keeps heading and size
apart.

Refused (:class:`PoseError`, with ``reason``): a target of the other handedness
(det A_g / det A < 0: a reflection, reachable only through a flat image), a degenerate
measured image (smallest singular value of A below ``min_scale``: flat, and no affine motion
unflattens it), and an invalid target. Sampled use: the station recomputes the field from a
fresh fit at >= 2 Hz and holds it in between. Held for a period dt, each update removes the
fraction dt/tau of the remaining error, so the held loop is stable for tau > dt / 2; the age of
the fit plus the activation margin act as a delay on top, so keep tau several times their sum
(default 4 s against 0.5 s updates).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from swarmctl.formation import FormationError


class PoseError(FormationError):
    """A pose target the controller refuses; ``reason`` is one of REASONS."""

    REASONS = ("reflection", "degenerate", "target")

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------- rotations
def rotation(m: int, heading: float = 0.0, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """2D: rotation by `heading` rad counter-clockwise; 3D: Rz(heading) Ry(pitch) Rx(roll)
    (yaw-pitch-roll about the swarm frame's z, then the new y, then the new x; ENU)."""
    if m == 2:
        c, s = math.cos(heading), math.sin(heading)
        return np.array([[c, -s], [s, c]])
    if m == 3:
        return Rotation.from_euler("ZYX", [heading, pitch, roll]).as_matrix()
    raise FormationError(f"pose control works in 2D or 3D, got dimension {m}")


def rotation_log(Y: np.ndarray) -> np.ndarray:
    """The skew matrix L with expm(L) = Y for a rotation Y, rotation angle in [0, pi]."""
    m = Y.shape[0]
    if m == 2:
        th = math.atan2(Y[1, 0], Y[0, 0])
        return np.array([[0.0, -th], [th, 0.0]])
    w = Rotation.from_matrix(Y).as_rotvec()
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_angle(Y: np.ndarray) -> float:
    """The angle [rad, 0..pi] of a rotation Y."""
    L = rotation_log(Y)
    return float(np.linalg.norm(L) / math.sqrt(2.0))


def polar(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A = R P with R orthogonal (det R = sign det A) and P symmetric positive semidefinite."""
    U, s, Vt = np.linalg.svd(A)
    R = U @ Vt
    P = Vt.T @ np.diag(s) @ Vt
    return R, 0.5 * (P + P.T)


def euler(R: np.ndarray) -> tuple[float, float, float]:
    """(heading, pitch, roll) [rad] of a 3D rotation (inverse of :func:`rotation`); 2D: the
    heading and two zeros."""
    if R.shape[0] == 2:
        return math.atan2(R[1, 0], R[0, 0]), 0.0, 0.0
    yaw, pitch, roll = Rotation.from_matrix(R).as_euler("ZYX")
    return float(yaw), float(pitch), float(roll)


# --------------------------------------------------------------------------- target and pose
@dataclass(frozen=True, eq=False)
class PoseTarget:
    """Where the image should be: p_i = A p*_c,i + b with A = A_target, b = centre."""

    centre: np.ndarray
    A: np.ndarray

    def __post_init__(self) -> None:
        A = np.array(self.A, dtype=float)
        c = np.array(self.centre, dtype=float).reshape(-1)
        m = c.size
        if m not in (2, 3) or A.shape != (m, m):
            raise PoseError("target", f"a pose target needs a centre of 2 or 3 coordinates and "
                            f"an m x m matrix, got {c.shape} and {A.shape}")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(c))):
            raise PoseError("target", "pose target contains NaN or infinity")
        s = np.linalg.svd(A, compute_uv=False)
        if s[-1] <= 1e-9 * max(s[0], 1e-300):
            raise PoseError("target", "pose target is flat (a singular A): choose a scale and "
                            "aspect > 0")
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "centre", c)

    @property
    def m(self) -> int:
        return self.centre.size

    @classmethod
    def build(cls, centre, scale: float, heading: float = 0.0, pitch: float = 0.0,
              roll: float = 0.0, aspect: float = 1.0, aspect_z: float = 1.0,
              shear: tuple[float, ...] | float = 0.0) -> PoseTarget:
        """A_g = scale R(heading, pitch, roll) D H: the reference sheared by H (unit upper
        triangular: 2D [[1, shear], [0, 1]]; 3D shear = (xy, xz, yz)), stretched by D
        (det 1: 2D diag(sqrt a, 1/sqrt a), a = aspect = x:y; 3D diag(a, 1, a_z) normalised,
        a_z = z:y), scaled, then rotated. Angles in radians."""
        c = np.asarray(centre, dtype=float).reshape(-1)
        m = c.size
        for name, v in (("scale", scale), ("aspect", aspect), ("aspect_z", aspect_z)):
            if not (math.isfinite(v) and v > 0):
                raise PoseError("target", f"pose {name} must be > 0, got {v!r}")
        if m == 2:
            D = np.diag([math.sqrt(aspect), 1.0 / math.sqrt(aspect)])
            k = float(np.atleast_1d(shear)[0])
            H = np.array([[1.0, k], [0.0, 1.0]])
        else:
            D = np.diag([aspect, 1.0, aspect_z]) / (aspect * aspect_z) ** (1.0 / 3.0)
            sh = np.zeros(3) + np.asarray(shear, dtype=float).reshape(-1)
            H = np.array([[1.0, sh[0], sh[1]], [0.0, 1.0, sh[2]], [0.0, 0.0, 1.0]])
        return cls(c, scale * rotation(m, heading, pitch, roll) @ D @ H)

    @classmethod
    def from_params(cls, params: Mapping[str, float], A: np.ndarray,
                    b: np.ndarray) -> PoseTarget:
        """The target of a `pose` mode's parameters, defaults from the measured image (A, b).

        x, y[, z]: centre (default: the current centre); heading[, pitch, roll] in degrees
        (default: the current orientation, the rotation factor of A); scale (default
        |det A|^(1/m), the current size); aspect, aspect_z, shear[, shear_xz, shear_yz]
        (default: the reference's own proportions).
        """
        A = np.asarray(A, dtype=float)
        b = np.asarray(b, dtype=float).reshape(-1)
        m = b.size
        known = {"x", "y", "heading", "scale", "aspect", "shear"} | (
            {"z", "pitch", "roll", "aspect_z", "shear_xz", "shear_yz"} if m == 3 else set())
        unknown = sorted(set(params) - known)
        if unknown:
            raise PoseError("target", f"mode 'pose' takes no parameter {unknown[0]!r} in {m}D; "
                            f"it accepts: {', '.join(sorted(known))}")
        centre = b.copy()
        for k, name in enumerate("xyz"[:m]):
            if name in params:
                centre[k] = float(params[name])
        R, _ = polar(A)
        if np.linalg.det(R) < 0:
            raise PoseError("reflection", "the current image is a mirror image of the "
                            "reference: no rotation target is defined for it")
        yaw, pitch, roll = euler(R)
        deg = math.pi / 180.0
        yaw = float(params["heading"]) * deg if "heading" in params else yaw
        pitch = float(params["pitch"]) * deg if "pitch" in params else pitch
        roll = float(params["roll"]) * deg if "roll" in params else roll
        scale = float(params.get("scale", abs(np.linalg.det(A)) ** (1.0 / m)))
        shear: tuple[float, ...] = (float(params.get("shear", 0.0)),)
        if m == 3:
            shear = (shear[0], float(params.get("shear_xz", 0.0)),
                     float(params.get("shear_yz", 0.0)))
        return cls.build(centre, scale, yaw, pitch, roll, float(params.get("aspect", 1.0)),
                         float(params.get("aspect_z", 1.0)), shear)


@dataclass(frozen=True)
class PoseDeviation:
    """How far the image is from the target: centre [m], rotation [rad], stretch (relative)."""

    centre: float
    angle: float
    shape: float

    def within(self, tol: PoseTolerance) -> bool:
        return self.centre <= tol.centre and self.angle <= tol.angle and self.shape <= tol.shape


@dataclass(frozen=True)
class PoseTolerance:
    centre: float = 0.2  # m
    angle: float = math.radians(2.0)  # rad
    shape: float = 0.02  # |P - P_g|_F / |P_g|_F


def deviation(A: np.ndarray, b: np.ndarray, target: PoseTarget) -> PoseDeviation:
    R, P = polar(np.asarray(A, dtype=float))
    Rg, Pg = polar(target.A)
    return PoseDeviation(float(np.linalg.norm(np.asarray(b) - target.centre)),
                         rotation_angle(R.T @ Rg) if np.linalg.det(R.T @ Rg) > 0 else math.pi,
                         float(np.linalg.norm(P - Pg) / np.linalg.norm(Pg)))


# --------------------------------------------------------------------------- the controller
@dataclass(frozen=True, eq=False)
class PoseCommand:
    """The field to publish (body frame, unscaled: publish it with kappa = 1)."""

    T: np.ndarray
    t: np.ndarray
    deviation: PoseDeviation
    done: bool  # within tolerance: the mission phase may end
    slowdown: float  # the saturation factor c applied (1 = none)


@dataclass(frozen=True, eq=False)
class PoseController:
    """Pose control of one formation towards one target (see the module docstring).

    reference   the reference shape as written (n x m); the controller centres it
    tau         time constant of the approach [s]
    max_speed   no agent is commanded faster than this on the shape set [m/s]
    max_rate    bound of |T|_2 [1/s] (how fast the image may turn or stretch)
    min_scale   a measured image with a smaller singular value of A is refused as degenerate
    stable      optional check stable(T, t) -> bool (e.g. the design's off-shape abscissa < 0 at
                the flown h); a field it rejects is halved until accepted (up to 20 times)
    """

    reference: np.ndarray
    target: PoseTarget
    tau: float = 4.0
    max_speed: float = 2.0
    max_rate: float = 0.3
    min_scale: float = 0.05
    tolerance: PoseTolerance = PoseTolerance()
    stable: Callable[[np.ndarray, np.ndarray], bool] | None = None

    def __post_init__(self) -> None:
        ref = np.asarray(self.reference, dtype=float)
        if ref.ndim != 2 or ref.shape[1] != self.target.m:
            raise PoseError("target", f"reference of shape {ref.shape} for a {self.target.m}D "
                            "target")
        for name in ("tau", "max_speed", "max_rate"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise PoseError("target", f"pose {name} must be > 0, got {v!r}")
        object.__setattr__(self, "reference", ref - ref.mean(axis=0))
        Rg, Pg = polar(self.target.A)
        object.__setattr__(self, "_Rg", Rg)
        object.__setattr__(self, "_Pg", Pg)

    def step(self, A: np.ndarray, b: np.ndarray) -> PoseCommand:
        """The field for the measured image (A, b) (from shape.affine_image on the centred
        reference). Raises PoseError for a degenerate image or a reflection."""
        A = np.asarray(A, dtype=float)
        b = np.asarray(b, dtype=float).reshape(-1)
        m = self.target.m
        if A.shape != (m, m) or b.shape != (m,):
            raise PoseError("target", f"measured image has A {A.shape}, b {b.shape}; the target "
                            f"is {m}D")
        scales = np.linalg.svd(A, compute_uv=False)
        if not np.all(np.isfinite(scales)) or scales[-1] < self.min_scale:
            raise PoseError("degenerate", f"the formation's image is degenerate: smallest "
                            f"principal scale {scales[-1]:.3g} < {self.min_scale:g}; it stays "
                            "flat under every affine motion (take off at distinct altitudes)")
        if np.linalg.det(A) * np.linalg.det(self.target.A) < 0:
            raise PoseError("reflection", "the target is a mirror image of the current "
                            "formation: a continuous affine motion would have to flatten it "
                            "on the way; choose a target of the same handedness")
        R, P = polar(A)
        Y = R.T @ self._Rg
        L = rotation_log(Y)
        Pinv = np.linalg.inv(P)
        T = (Pinv @ L @ P + Pinv @ self._Pg - np.eye(m)) / self.tau
        t = np.linalg.solve(A, self.target.centre - b) / self.tau
        dev = PoseDeviation(float(np.linalg.norm(b - self.target.centre)),
                            float(np.linalg.norm(L) / math.sqrt(2.0)),
                            float(np.linalg.norm(P - self._Pg) / np.linalg.norm(self._Pg)))
        c = 1.0
        V = (self.reference @ T.T + t) @ A.T  # agents' velocities on the image
        vmax = float(np.sqrt((V * V).sum(axis=1)).max()) if V.size else 0.0
        if vmax > self.max_speed:
            c = self.max_speed / vmax
        rate = float(np.linalg.norm(T, 2))
        if rate * c > self.max_rate:
            c = self.max_rate / rate
        if self.stable is not None:
            for _ in range(20):
                if self.stable(c * T, c * t):
                    break
                c *= 0.5
            else:
                c = 0.0
        return PoseCommand(c * T, c * t, dev, dev.within(self.tolerance), c)
