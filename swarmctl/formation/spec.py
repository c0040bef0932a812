"""What a design is asked for: the reference shape, the graph, the modes and the gain policy.

Plain frozen values, already validated: swarmctl/config/formation.py builds them from formation
files (and names the file and field of any mistake); the design step (design.py) takes them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

MODE_KINDS = ("kappa", "field", "preset")
ROUTES = ("auto", "psd", "gain")


@dataclass(frozen=True)
class ModeSpec:
    """One mode of a formation file.

    kind 'kappa': params maps motion names to coordinates kappa_c;
    kind 'field': params = {'T': m x m nested tuple, 't': m tuple};
    kind 'preset': params = {'preset': name, **that preset's parameters}.
    The field is multiplied by `scale`.
    """

    name: str
    kind: str
    params: Mapping[str, Any]
    description: str = ""
    scale: float = 1.0


@dataclass(frozen=True)
class GainSpec:
    h: float | None = None  # fixed h instead of the recommended one
    margin: float = 2.0  # recommended h >= margin * max_mode h_critical
    decay: float = 2.0  # off-shape decay >= decay * the fastest on-shape motion rate
    min_decay: float = 0.1  # ... and >= this rate [1/s]


@dataclass(frozen=True, eq=False)
class FormationConfig:
    name: str
    source: str
    dimension: int
    reference: np.ndarray  # (n, m) as written
    edges: tuple[tuple[int, int], ...]  # 0-based, file order
    modes: Mapping[str, ModeSpec]
    description: str = ""
    route: str = "auto"
    gain: GainSpec = field(default_factory=GainSpec)

    @property
    def n(self) -> int:
        return int(self.reference.shape[0])
