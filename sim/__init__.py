"""footlab numerics: parameters -> model -> gain design -> simulation -> metrics.

Pure numerics: nothing here imports ``server``, viser or FastAPI. The names below load on
first use (PEP 562), so ``import footlab.sim.params`` does not pull in the designer (numba,
scipy) with them.
"""

from __future__ import annotations

import importlib
import sys
import types
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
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

_LAZY = {
    "BalanceParams": "footlab.sim.params",
    "FootlabError": "footlab.sim.checks",
    "DesignError": "footlab.sim.checks",
    "CASES": "footlab.sim.design",
    "Design": "footlab.sim.design",
    "design": "footlab.sim.design",
    "design_batch": "footlab.sim.design",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'footlab.sim' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})


class _Package(types.ModuleType):
    """``footlab.sim.design`` is the function, as it was when this package imported it eagerly.

    Importing a submodule binds it as an attribute of its package, and the function
    ``design`` shares its name with the module ``design``: without this, whether
    ``from footlab.sim import design`` gave the function or the module would depend on
    what had been imported before.
    """

    def __setattr__(self, name: str, value: Any) -> None:
        if name == "design" and isinstance(value, types.ModuleType):
            value = value.design
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
