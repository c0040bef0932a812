"""Pure mathematics of leaderless affine formations: no I/O, no clocks, no sockets.

framework  reference shape p* + graph -> incidence, stress space, diagnoses
stress     stress weights w (PSD route) or w with diagonal gains K (gain route)
motion     affine velocity fields (T, t), complete basis, named motions, presets, mu design
stability  exact critical gain h*, Theorem 1 bound, recommended h, largest control period
shape      affine fit of positions to p* and the (scale-free) shape error
design     FormationDesign: all of the above for one formation config
"""

from swarmctl.errors import SwarmctlError


class FormationError(SwarmctlError):
    """A formation that cannot be designed: says what is wrong, where, and how to fix it."""


__all__ = ["FormationError"]
