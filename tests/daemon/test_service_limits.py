"""`ctl start` and `run` refuse a recipe that breaks the limits (issue 14 item 6); the loop stays idle."""
from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from rtmd.daemon.service import Daemon
from rtmd.limits import RecipeLimitError
from tests.daemon.conftest import SHORT, make_config, make_loop

#: A recipe asking for 300 C (the default limit leaves 220 - 10 = 210 C for targets) at 2 C/min.
HOT_TOML = """name = "hot"
[[segments]]
kind = "ramp"
name = "to 300"
target_c = 300.0
rate_c_per_min = 2.0
[[segments]]
kind = "end"
"""


def _recipes(tmp_path: Path) -> Path:
    d = tmp_path / "recipes"
    d.mkdir()
    (d / "hot.toml").write_text(HOT_TOML)
    return d


def test_ctl_start_refuses_a_recipe_above_the_limit_naming_segment_and_field(tmp_path: Path, components) -> None:
    cfg = make_config(tmp_path, recipes={"directory": str(_recipes(tmp_path))})

    async def main():
        loop, drv, model = make_loop(cfg, components)
        await drv.start()
        with pytest.raises(RecipeLimitError) as err:
            await loop.command("start", {"recipe": "hot"}, drv.t_s)
        refused = (loop.mode, loop.runner, loop.recorder.run_id, model.enabled)
        # the loop keeps running and still starts a recipe within the limits
        await drv.run_until(drv.t_s + 20.0)
        res = loop.start_recipe(SHORT, drv.t_s)
        mode = loop.mode
        await loop.shutdown("test")
        return str(err.value), refused, res, mode

    msg, refused, res, mode = asyncio.run(main())
    assert msg.splitlines() == ["recipe hot breaks the limits:",
                                "  segments[0] (to 300).target_c: 300 C is above 210 C, safety.overtemp_limit_c "
                                "220 C minus safety.recipe_margin_c 10 C"]
    assert refused == ("idle", None, None, False)
    assert res["recipe"] == "short" and mode == "auto"


def test_run_refuses_an_autostart_recipe_that_breaks_the_limits(tmp_path: Path) -> None:
    cfg = make_config(tmp_path, recipes={"directory": str(_recipes(tmp_path))}, service={"autostart_recipe": "hot"})
    with pytest.raises(ValueError, match=r"service\.autostart_recipe: recipe hot breaks the limits:\n"
                                         r"  segments\[0\] \(to 300\)\.target_c: 300 C is above 210 C"):
        Daemon(cfg)
