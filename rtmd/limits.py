"""Limits checked together: the mold's, the over-temperature limit and every recipe's (C, C/min).

The chain (issue 14):

- ``safety.overtemp_limit_c`` <= the mold's ``limits.max_temperature_c``
  (:func:`rtmd.safety.settings.check_settings_for_mold`);
- every recipe target (a ramp's ``target_c``, which every later hold keeps) <=
  ``safety.overtemp_limit_c`` - ``safety.recipe_margin_c``;
- every ramp's rate finite (the recipe refuses ``inf`` when it loads), positive (a ramp to the
  temperature it starts from has none) and <= the mold's ``limits.max_ramp_rate_c_per_min``,
  heating or cooling; a ramp given by ``duration_s`` has the rate its span over its duration gives,
  so its first ramp depends on the temperature the recipe starts from.

:func:`recipe_limit_errors` names each segment and field that breaks a limit;
:func:`check_recipe_limits` raises them. ``rtmd check-config`` applies it to the configured recipes,
``rtmd ctl start`` to the recipe it is asked to start (from the mold's measured temperature),
``rtmd recipe check`` to a file. Pure: no I/O.
"""
from __future__ import annotations

from dataclasses import dataclass

from rtmd.mold import Mold
from rtmd.recipe import Recipe, RecipeError, plan_recipe
from rtmd.safety.settings import SafetySettings

__all__ = ["RecipeLimits", "RecipeLimitError", "recipe_limit_errors", "check_recipe_limits"]

#: Slack on the comparisons, C and C/min (a 2 C/min ramp over the duration it implies is still 2 C/min).
LIMIT_TOLERANCE = 1e-9


class RecipeLimitError(RecipeError):
    """A recipe breaks the mold's or the safety layer's limits; one line per segment and field."""


@dataclass(frozen=True)
class RecipeLimits:
    """What a recipe may ask of a mold under given safety settings.

    Attributes
    ----------
    mold_name : the mold the limits are for.
    overtemp_limit_c : ``safety.overtemp_limit_c``, C.
    recipe_margin_c : ``safety.recipe_margin_c``, C.
    max_temperature_c : the mold's ``limits.max_temperature_c``, C.
    max_ramp_rate_c_per_min : the mold's ``limits.max_ramp_rate_c_per_min``, C/min.
    """

    mold_name: str
    overtemp_limit_c: float
    recipe_margin_c: float
    max_temperature_c: float
    max_ramp_rate_c_per_min: float

    @classmethod
    def of(cls, mold: Mold, safety: SafetySettings) -> RecipeLimits:
        """The limits of ``mold`` under the ``[safety]`` settings ``safety``."""
        return cls(mold.name, float(safety.overtemp_limit_c), float(safety.recipe_margin_c),
                   float(mold.limits.max_temperature_c), float(mold.limits.max_ramp_rate_c_per_min))

    @property
    def max_target_c(self) -> float:
        """The highest temperature a recipe may ask for, C: the over-temperature limit minus the margin."""
        return self.overtemp_limit_c - self.recipe_margin_c

    def describe(self) -> str:
        """One line: what the targets and the ramps may reach, and where each bound comes from."""
        return (f"targets <= {self.max_target_c:g} C (safety.overtemp_limit_c {self.overtemp_limit_c:g} C - "
                f"safety.recipe_margin_c {self.recipe_margin_c:g} C; mold {self.mold_name} "
                f"limits.max_temperature_c {self.max_temperature_c:g} C), ramps <= "
                f"{self.max_ramp_rate_c_per_min:g} C/min (limits.max_ramp_rate_c_per_min)")


def recipe_limit_errors(recipe: Recipe, limits: RecipeLimits, *, start_temp_c: float) -> list[str]:
    """Every way ``recipe``, started from ``start_temp_c`` (C), breaks ``limits``: ``segments[i] (name).field: why``.

    Empty when the recipe keeps within them.
    """
    errors: list[str] = []
    for seg, plan in zip(recipe.segments, plan_recipe(recipe, start_temp_c), strict=False):
        if plan.kind != "ramp":
            continue
        where = f"segments[{plan.index}] ({plan.name})"
        if plan.to_c > limits.max_target_c + LIMIT_TOLERANCE:
            errors.append(f"{where}.target_c: {plan.to_c:g} C is above {limits.max_target_c:g} C, "
                          f"safety.overtemp_limit_c {limits.overtemp_limit_c:g} C minus safety.recipe_margin_c "
                          f"{limits.recipe_margin_c:g} C")
        rate = abs(plan.rate_c_per_min or 0.0)
        if rate > limits.max_ramp_rate_c_per_min + LIMIT_TOLERANCE:
            field = "rate_c_per_min" if getattr(seg, "rate_c_per_min", None) is not None else "duration_s"
            how = "" if field == "rate_c_per_min" or plan.end_s is None else (
                f" ({plan.from_c:g} -> {plan.to_c:g} C over {plan.end_s - plan.start_s:g} s)"
            )
            errors.append(f"{where}.{field}: ramps at {rate:.3g} C/min{how}, faster than mold {limits.mold_name}'s "
                          f"limits.max_ramp_rate_c_per_min {limits.max_ramp_rate_c_per_min:g} C/min")
    return errors


def check_recipe_limits(recipe: Recipe, limits: RecipeLimits, *, start_temp_c: float,
                        source: str | None = None) -> None:
    """Raise :class:`RecipeLimitError` naming every segment and field of ``recipe`` that breaks ``limits``.

    ``start_temp_c``: the temperature the recipe starts from, C (the first ramp's start); ``source``:
    where the recipe came from, for the message (default: its name).
    """
    errors = recipe_limit_errors(recipe, limits, start_temp_c=start_temp_c)
    if errors:
        head = f"recipe {recipe.name}" + (f" ({source})" if source else "") + " breaks the limits:"
        raise RecipeLimitError("\n".join([head, *(f"  {e}" for e in errors)]))
