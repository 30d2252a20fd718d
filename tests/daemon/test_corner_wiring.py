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


#: 2 C/min from about 23 C to 70 C: a ramp of about 1410 s, longer than the horizon (6 x 200 s), so its
#: end walks through every instant of the horizon, between two instants.
LONG_RAMP_TOML = RAMP_TOML.replace("target_c = 30.0", "target_c = 70.0")


def _ramp_end_run(tmp_path: Path, *, prepare: bool) -> tuple[list[str], list[np.ndarray]]:
    """The ramp's end under the standard MPC: where each QP structure was built ('step' or 'prepare')
    and the duties of every step; ``prepare`` False: the daemon's preparation builds nothing."""
    cfg = make_config(tmp_path, controller={"variant": "standard"})
    comps = build_components(cfg)
    built: list[str] = []
    duties: list[np.ndarray] = []

    async def main():
        loop, drv, _ = make_loop(cfg, comps)
        ctl = loop.controller
        build, step, ready = ctl._build_structure, ctl.step, ctl.prepare
        where = {"now": "idle"}

        def spy_build(*args):
            built.append(where["now"])
            return build(*args)

        def spy_step(inputs):
            where["now"] = "step"
            try:
                result = step(inputs)
            finally:
                where["now"] = "idle"
            duties.append(np.asarray(result.duties).copy())
            return result

        def spy_prepare(inputs):
            if not prepare:
                return False
            where["now"] = "prepare"
            try:
                return ready(inputs)
            finally:
                where["now"] = "idle"

        ctl._build_structure, ctl.step, ctl.prepare = spy_build, spy_step, spy_prepare
        await drv.start()
        loop.start_recipe(Recipe.from_toml(LONG_RAMP_TOML, source="corner"), drv.t_s)
        await drv.run_until(drv.t_s + 2400.0)
        await loop.shutdown("test over")

    asyncio.run(main())
    return built, duties


def test_the_next_step_s_qp_is_built_before_its_cycle_and_changes_no_duty(tmp_path: Path) -> None:
    """At the ramp's end each cycle meets a new corner position, so a new QP structure: the daemon
    builds it after the previous cycle's write (Controller.prepare), not between the read and the
    write; the duties are those of building it in the step, bit for bit."""
    built, duties = _ramp_end_run(tmp_path / "prepared", prepare=True)
    built_lazy, duties_lazy = _ramp_end_run(tmp_path / "lazy", prepare=False)
    assert built_lazy.count("step") >= 3, "the ramp's end built too few structures to test anything"
    # the projection from the next instant covers that cycle's whole horizon, the far end included,
    # so every structure a step needed was built ahead of it
    assert built.count("step") == 0
    assert built.count("prepare") == built_lazy.count("step")
    assert len(duties) == len(duties_lazy)
    for a, b in zip(duties, duties_lazy, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_preparation_that_fails_leaves_the_cycles_to_their_steps(tmp_path: Path) -> None:
    """Controller.prepare raising (a bug, a projection that cannot be made) is logged, never the
    cycle's failure: every cycle still steps and writes, and no alarm is raised."""
    cfg = make_config(tmp_path, controller={"variant": "standard"})
    comps = build_components(cfg)
    calls = {"prepare": 0, "step": 0}

    async def main():
        loop, drv, _ = make_loop(cfg, comps)
        step = loop.controller.step

        def broken(inputs):
            calls["prepare"] += 1
            raise RuntimeError("prepare is broken")

        def counted(inputs):
            calls["step"] += 1
            return step(inputs)

        loop.controller.prepare, loop.controller.step = broken, counted  # type: ignore[method-assign]
        await drv.start()
        loop.start_recipe(Recipe.from_toml(LONG_RAMP_TOML, source="corner"), drv.t_s)
        await drv.run_until(drv.t_s + 1200.0)
        alarms = sorted(loop.alarm_messages())
        mode = loop.mode.value
        await loop.shutdown("test over")
        return alarms, mode

    alarms, mode = asyncio.run(main())
    assert calls["step"] >= 6 and calls["prepare"] >= calls["step"] - 1
    assert alarms == [] and mode == "auto"
