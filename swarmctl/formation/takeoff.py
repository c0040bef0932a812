"""Take-off altitudes that make a 3D start generic. Pure: no I/O.

Why: an affine motion keeps the rank of the image (dA/dt = A T), so if every vehicle takes off to
the same altitude the 3D start is planar, its projection onto the shape set is a flat image
(A with a zero singular value) and the formation stays flat for the whole flight: a rotation
out of that plane sweeps the agents through each other.

Choice: agent i climbs to

    z_i = altitude + scale (p*_i,z - mean p*_z) + jitter u_i,      u_i in [-1, 1]

i.e. to the altitude it has in the target image A = scale I centred at `altitude`. Then the
vertical row of the acquired A is (close to) (0, 0, scale): the smallest principal scale starts
near the nominal one instead of 0, and acquisition only has to move vehicles horizontally, so
vertical order (and the vertical separation that comes with it) is the one of the reference.
The jitter u_i is a fixed low-discrepancy sequence of the agent id (golden-ratio fractional
parts: every process and the offline simulator compute the same value, no random state, and
neighbouring ids get well-spread offsets); it separates agents whose reference altitudes are
equal (layers), which would otherwise climb to exactly the same altitude. If the lowest
altitude falls below ``floor`` every altitude is raised by the same amount (clamping one agent
alone would flatten the image again). A 2D formation flies one layer: every agent gets
``altitude`` (plus ``step`` x (id - 1) if the swarm layers its agents).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from swarmctl.formation import FormationError

GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def jitter_unit(agent_id: int) -> float:
    """u in [-1, 1): 2 frac(id x 0.618...) - 1, the agent's fixed jitter direction."""
    return 2.0 * ((agent_id * GOLDEN) % 1.0) - 1.0


def takeoff_altitudes(reference: np.ndarray, altitude: float, scale: float = 1.0,
                      jitter: float = 0.25, floor: float = 1.0,
                      ids: Sequence[int] | None = None, step: float = 0.0) -> np.ndarray:
    """Take-off altitude [m above home] of every agent (rows of `reference`, ids 1..n).

    reference  p* as written (n x m); m = 3 uses its z column, m = 2 gives one layer
    altitude    the formation's mean altitude; scale the formation's size (the image A = scale I)
    jitter     half-width of the per-agent offset [m]; floor the lowest altitude allowed [m]
    step       2D only: extra altitude per agent id (the swarm's altitude_step)
    """
    ref = np.asarray(reference, dtype=float)
    if ref.ndim != 2 or ref.shape[1] not in (2, 3) or ref.shape[0] < 1:
        raise FormationError(f"reference must be an (n, 2) or (n, 3) array, got {ref.shape}")
    n, m = ref.shape
    agent_ids = list(range(1, n + 1)) if ids is None else [int(i) for i in ids]
    if len(agent_ids) != n:
        raise FormationError(f"{len(agent_ids)} ids for {n} agents")
    for name, v in (("altitude", altitude), ("scale", scale), ("jitter", jitter),
                    ("floor", floor), ("step", step)):
        if not math.isfinite(v) or (name != "altitude" and v < 0):
            raise FormationError(f"take-off {name} must be a finite number"
                                 f"{' >= 0' if name != 'altitude' else ''}, got {v!r}")
    if m == 2:
        z = altitude + step * (np.asarray(agent_ids, dtype=float) - 1.0)
    else:
        z = (altitude + scale * (ref[:, 2] - ref[:, 2].mean())
             + jitter * np.array([jitter_unit(i) for i in agent_ids]))
    low = float(z.min())
    if low < floor:
        z = z + (floor - low)
    return z
