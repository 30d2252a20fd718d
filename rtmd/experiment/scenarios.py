"""The paper's test sequences S1 and S2 (shared/spec/scenarios.md) and the figures it reports.

A :class:`Scenario` says how to set the plant up (cavity content, fitted
thermocouples), which shipped recipe to play, when the operator releases a
wait-for-operator hold (scripted), and which sensors the indicators use. The
indicator window (t_i, t_f) comes from the recipe runner of the run itself
(the recipe's ``[indicators]`` table), so it follows the recipe.

Times plant s, temperatures C.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal

from rtmd.mold import Mold
from rtmd.recipe import HoldSegment, Recipe, load_recipe

__all__ = [
    "Scenario",
    "SCENARIOS",
    "PAPER_FIGURES",
    "RTM_BAND_C",
    "get_scenario",
    "final_hold_index",
]

#: Deviation RTM processes normally tolerate, C (scenarios.md: "2 to 3 C").
RTM_BAND_C = 3.0


@dataclass(frozen=True)
class Scenario:
    """One test sequence of scenarios.md.

    Attributes
    ----------
    name : "S1" or "S2".
    recipe : name of the shipped recipe played, or a :class:`~rtmd.recipe.Recipe` (shortened benches).
    cavity : cavity content from t = 0.
    fitted : thermocouples fitted (the others read open); the indicators use these.
    release_s : plant time the operator releases the wait-for-operator hold (None: no wait).
    inject_on_release : the resin injection starts at the release (S2).
    description : one line for tables.
    """

    name: str
    recipe: str | Recipe
    cavity: Literal["empty", "dry_preform", "panel"]
    fitted: tuple[str, ...]
    release_s: float | None
    inject_on_release: bool
    description: str

    def load_recipe(self) -> Recipe:
        """The recipe of the scenario; its indicator sensors must be the fitted ones."""
        recipe = self.recipe if isinstance(self.recipe, Recipe) else load_recipe(self.recipe)
        if recipe.indicators is None:
            raise ValueError(f"recipe {recipe.name!r} has no [indicators] table: scenario {self.name} needs one")
        if tuple(recipe.indicators.fitted_sensors) != self.fitted:
            raise ValueError(f"recipe {recipe.name!r} fits {list(recipe.indicators.fitted_sensors)} but "
                             f"scenario {self.name} fits {list(self.fitted)}")
        return recipe

    def fitted_indices(self, mold: Mold) -> list[int]:
        """Channel indices (0-based) of the fitted thermocouples in ``mold``."""
        ids = list(mold.sensor_ids)
        missing = [s for s in self.fitted if s not in ids]
        if missing:
            raise ValueError(f"scenario {self.name}: thermocouples {missing} are not in the mold")
        return [ids.index(s) for s in self.fitted]


_ALL14 = tuple(f"T{i}" for i in range(1, 15))
_CONTROL6 = tuple(f"T{i}" for i in range(1, 7))

#: The scenarios of shared/spec/scenarios.md.
SCENARIOS: Mapping[str, Scenario] = MappingProxyType({
    "S1": Scenario(name="S1", recipe="S1", cavity="empty", fitted=_ALL14, release_s=None, inject_on_release=False,
                   description="empty mold, 120 C then 180 C, T1..T14"),
    "S2": Scenario(name="S2", recipe="S2", cavity="dry_preform", fitted=_CONTROL6, release_s=6000.0,
                   inject_on_release=True,
                   description="molding: preform, injection at 6000 s, cure at 185 C, T1..T6"),
})

#: The paper's table "Indicators for the analyzed control algorithms", C, in the order
#: (avg,stat, ref,stat, avg,global, ref,global) of :data:`rtmd.core.indicators.INDICATOR_KEYS`.
PAPER_FIGURES: Mapping[tuple[str, str], tuple[float, float, float, float]] = MappingProxyType({
    ("S1", "standard"): (2.09, 2.44, 2.27, 4.73),
    ("S1", "extended"): (2.00, 2.43, 2.08, 3.81),
    ("S1", "symmetric"): (0.69, 0.76, 1.48, 2.95),
    ("S2", "symmetric"): (0.27, 0.35, 1.17, 3.34),
})


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (raises ValueError naming the known ones)."""
    try:
        return SCENARIOS[name]
    except KeyError:
        raise ValueError(f"unknown scenario {name!r}; expected one of {list(SCENARIOS)}") from None


def final_hold_index(recipe: Recipe) -> int:
    """Index of the last hold segment before the recipe's end (the final hold of the max-deviation check)."""
    for i in range(len(recipe.segments) - 1, -1, -1):
        if isinstance(recipe.segments[i], HoldSegment):
            return i
    raise ValueError(f"recipe {recipe.name!r} has no hold segment")
