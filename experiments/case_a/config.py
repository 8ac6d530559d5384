"""Everything a case-A reproduction depends on: the configuration and the ablation rows.

Its own module so that the command (``reproduce``) and the outputs (``output``) both read it
without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from experiments.case_a.data import N_NORMAL_SETTINGS
from solver.formulation import Formulation

ABLATIONS: tuple[tuple[str, tuple[tuple[str, Any], ...]], ...] = (
    ("all fixes (default)", ()),
    ("elastic=False", (("formulation", Formulation(elastic=False)),)),
    ("drop_uninformative=False", (("formulation", Formulation(drop_uninformative=False)),)),
    ("normalize=False", (("formulation", Formulation(normalize=False)),)),
    ('beta_mode="variable" (floor = beta)', (("formulation", Formulation(beta_mode="variable")),)),
    (
        'beta_mode="variable", beta_floor=0 (as printed)',
        (("formulation", Formulation(beta_mode="variable", beta_floor=0.0)),),
    ),
    (
        "as printed: variable beta >= 0, no fixes",
        (
            (
                "formulation",
                Formulation(
                    beta_mode="variable",
                    beta_floor=0.0,
                    elastic=False,
                    drop_uninformative=False,
                    normalize=False,
                ),
            ),
        ),
    ),
)


@dataclass(frozen=True)
class CaseAConfig:
    """Everything a case-A reproduction depends on."""

    runs: int = 10
    seed: int = 0
    gamma: float = 0.9
    sigma: float = 0.05
    lam: float = 10.0
    eps: tuple[float, ...] = (0.01, 0.1, 0.5)
    settings: tuple[int, ...] = N_NORMAL_SETTINGS
    milp_time_limit_s: float = 20.0
    grid_points: int = 21
    sensitivity_gammas: tuple[float, ...] = (0.1, 0.3, 0.5, 0.7, 0.9, 0.95)
    sensitivity_sigmas: tuple[float, ...] = (0.02, 0.05, 0.1, 0.2)
    sensitivity_runs: int = 10
    ablation_runs: int = 10
    equivalence_gammas: tuple[float, ...] = (0.5, 0.7, 0.9, 0.95, 0.99)
    ceiling_samples: int = 50000
    ceiling_replications: int = 100

    @classmethod
    def quick(cls, seed: int = 0) -> CaseAConfig:
        """A reduced run (under a minute) that still exercises every table and figure."""
        return cls(
            runs=1,
            seed=seed,
            milp_time_limit_s=2.0,
            grid_points=7,
            sensitivity_gammas=(0.7, 0.9),
            sensitivity_sigmas=(0.05, 0.1),
            sensitivity_runs=1,
            ablation_runs=1,
            equivalence_gammas=(0.9,),
            ceiling_samples=2000,
            ceiling_replications=2,
        )
