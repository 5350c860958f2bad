"""footlab numerics: parameters -> model -> gain design -> simulation -> metrics.

Pure numerics: nothing here imports ``server``, viser or FastAPI.
"""

from sim.checks import DesignError, FootlabError
from sim.design import CASES, Design, design, design_batch
from sim.params import BalanceParams

__all__ = [
    "CASES",
    "BalanceParams",
    "Design",
    "DesignError",
    "FootlabError",
    "design",
    "design_batch",
]
