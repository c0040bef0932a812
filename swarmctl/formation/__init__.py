"""Pure mathematics of leaderless affine formations: no I/O, no clocks, no sockets, and no import
from the rest of swarmctl (tests/unit/test_layers.py checks it).

spec       the formation a design is asked for: FormationConfig, ModeSpec, GainSpec
framework  reference shape p* + graph -> incidence, stress space, diagnoses
lmi        the conditioning SDP of the PSD route (our interior-point method, cvxpy fallback)
diagnose   why a framework has no usable stress, and edges that would fix it
stress     stress weights w (PSD route) or w with diagonal gains K (gain route)
motion     affine velocity fields (T, t), complete basis, named motions, presets, mu design
stability  exact critical gain h*, Theorem 1 bound, recommended h, largest control period
shape      affine fit of positions to p*, the (scale-free) shape error, the formation size
design     FormationDesign: all of the above for one formation config
document   Design: the design document the launcher and the ground station use (to_json and
           from_json), and the one resolver of mode names
row        AgentRow, one agent's row of it, and the basis names (pure Python: agents need no numpy)
simulate   offline closed-loop trajectories
errors     FormationError, DesignError (and the root SwarmctlError, see errors.py)
"""

from swarmctl.formation.errors import DesignError, FormationError

__all__ = ["DesignError", "FormationError"]
