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


def _seen(tmp_path: Path, weight: float | None) -> list:
    settings = {} if weight is None else {"corner_weight": weight}
    cfg = make_config(tmp_path, controller={"variant": "standard", "settings": settings})
    comps = build_components(cfg)
    got: list = []

    async def main():
        loop, drv, _ = make_loop(cfg, comps)
        step = loop.controller.step

        def spy(inputs):
            got.append((drv.t_s, loop.last_reference_c, np.asarray(inputs.reference_c),
                        inputs.intersample_reference_c))
            return step(inputs)

        loop.controller.step = spy  # type: ignore[method-assign]
        await drv.start()
        loop.start_recipe(Recipe.from_toml(RAMP_TOML, source="corner"), drv.t_s)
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
