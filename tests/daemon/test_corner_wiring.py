"""The daemon hands the MPC the reference between the control instants when its corner cost is on."""
from __future__ import annotations

import asyncio
from pathlib import Path

import numpy as np

from rtmd.control.corner_cost import CORNER_SUBSTEPS
from rtmd.daemon.service import build_components
from rtmd.recipe import Recipe
from tests.daemon.conftest import make_config, make_loop

#: A ramp of 2 C/min from the mold's temperature to 30 C: it ends between two control instants.
RAMP_TOML = """
name = "corner"
[[segments]]
kind = "ramp"
name = "ramp"
target_c = 30.0
rate_c_per_min = 2.0
[[segments]]
kind = "hold"
name = "hold"
duration_s = 3000.0
[[segments]]
kind = "end"
action = "heaters_off"
"""


def _seen(tmp_path: Path, weight: float | None, recipe_toml: str = RAMP_TOML) -> list:
    settings = {} if weight is None else {"corner_weight": weight}
    cfg = make_config(tmp_path, controller={"variant": "standard", "settings": settings})
    comps = build_components(cfg)
    got: list = []

    async def main():
        loop, drv, _ = make_loop(cfg, comps)
        step = loop.controller.step

        def spy(inputs):
            st = loop.runner.state if loop.runner is not None else None
            got.append((bool(st and st.held_back), loop.last_reference_c, np.asarray(inputs.reference_c),
                        inputs.intersample_reference_c))
            return step(inputs)

        loop.controller.step = spy  # type: ignore[method-assign]
        await drv.start()
        loop.start_recipe(Recipe.from_toml(recipe_toml, source="corner"), drv.t_s)
        await drv.run_until(drv.t_s + 800.0)
        await loop.shutdown("test over")

    asyncio.run(main())
    return got


def test_the_corner_cost_gets_the_reference_between_instants_and_without_it_none_is_made(tmp_path: Path) -> None:
    seen = _seen(tmp_path / "on", None)   # the default: on
    assert seen
    for _, ref_now, ref, fine in seen:
        assert fine is not None and fine.shape == (ref.size * CORNER_SUBSTEPS + 1,)
        assert fine[0] == ref_now                                    # m = 0: the reference now
        np.testing.assert_allclose(fine[CORNER_SUBSTEPS::CORNER_SUBSTEPS], ref)   # the instants agree
    # the ramp's end between two instants is in some cycle's fine reference, off its instants' chord
    assert any(np.ptp(np.diff(fine)) > 1e-6 for *_, fine in seen)
    assert all(fine is None for *_, fine in _seen(tmp_path / "off", 0.0))


#: A ramp faster than the mold can follow, with a tight holdback band: it is held back.
HELD_TOML = RAMP_TOML.replace('name = "corner"', 'name = "corner"\nholdback_band_c = 0.2').replace(
    "rate_c_per_min = 2.0", "rate_c_per_min = 2.5")


def test_no_corner_is_weighed_while_a_holdback_ramp_waits(tmp_path: Path) -> None:
    """A held-back ramp's projected end recedes every cycle: no corner of it is where the recipe will
    turn, so those cycles get no reference between instants (the others do: the test above)."""
    seen = _seen(tmp_path, None, HELD_TOML)
    held = [fine for held_back, *_, fine in seen if held_back]
    assert held, "the ramp was never held back: the test does not test anything"
    assert all(fine is None for fine in held)
