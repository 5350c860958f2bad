"""footlab numerics: parameters -> model -> gain design -> simulation -> metrics.

Pure numerics: nothing here imports ``server``, viser or FastAPI.
"""

from footlab.sim.checks import DesignError, FootlabError
from footlab.sim.design import CASES, Design, design, design_batch
from footlab.sim.params import BalanceParams

__all__ = [
    "CASES",
    "BalanceParams",
    "Design",
    "DesignError",
    "FootlabError",
    "design",
    "design_batch",
]
