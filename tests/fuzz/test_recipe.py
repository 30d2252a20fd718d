"""Fuzz: recipe files (``rtmd.recipe``) give a Recipe or a RecipeError naming the segment and key.

Sources: arbitrary text into ``Recipe.from_toml``; arbitrary segment lists into
``Recipe.from_dict``; each shipped recipe with one node replaced or removed; and every accepted
recipe must run (``RecipeRunner.start`` and a step) without any other exception.
"""
from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from rtmd.recipe import Recipe, RecipeError, RecipeRunner, load_recipe
from tests.fuzz.conftest import assert_clear, fuzz
from tests.fuzz.mutation import mutated_document, scalars, toml_values

SHIPPED = {name: tomllib.loads(resources.files("rtmd.data").joinpath(f"recipes/{name}.toml").read_text())
           for name in ("S1", "S2")}
KINDS = ("ramp", "hold", "bakeout", "wait_for_operator", "end", "cool")
SEGMENT_KEYS = ("kind", "name", "target_c", "rate_c_per_min", "duration_s", "until_s", "soak_band_c", "action",
                "prompt", "holdback_band_c", "duty")
#: Plant seconds a runner of an accepted recipe is advanced (one step), its start and the horizon read.
STEP_S = 200.0
START_C = 23.0
HORIZON = 6
N_CONTROL = 6


def _check(err: RecipeError, source: str) -> None:
    assert_clear(err, source)
    lines = str(err).splitlines()
    if lines[0] == f"invalid recipe {source}:":
        assert len(lines) >= 2 and all(line.startswith("  ") and ": " in line for line in lines[1:]), str(err)


def _runs(recipe: Recipe) -> None:
    runner = RecipeRunner(recipe)
    runner.start(0.0, START_C)
    runner.advance(STEP_S, np.full(N_CONTROL, START_C))
    ref = runner.reference_trajectory(STEP_S, HORIZON, STEP_S)
    assert ref.shape == (HORIZON,) and np.all(np.isfinite(ref)), ref


@fuzz(60)
@given(text=st.text(max_size=300))
def test_arbitrary_text(text: str) -> None:
    try:
        _runs(Recipe.from_toml(text, source="fuzz.toml"))
    except RecipeError as err:
        _check(err, "fuzz.toml")


segments = st.lists(st.dictionaries(st.sampled_from(SEGMENT_KEYS),
                                    st.one_of(st.sampled_from(KINDS), scalars), max_size=6), max_size=5)


@fuzz(100)
@given(data=st.fixed_dictionaries({"name": st.one_of(st.text(max_size=6), scalars), "segments": segments},
                                  optional={"indicators": toml_values, "extra": toml_values}))
def test_arbitrary_segments(data: dict) -> None:
    try:
        _runs(Recipe.from_dict(data, source="fuzz"))
    except RecipeError as err:
        _check(err, "fuzz")


@fuzz(60)
@given(name=st.sampled_from(sorted(SHIPPED)), data=st.data())
def test_one_bad_node_of_a_shipped_recipe_is_named(name: str, data: st.DataObject) -> None:
    doc, path = data.draw(mutated_document(SHIPPED[name]))
    try:
        recipe = Recipe.from_dict(doc, source=name)
    except RecipeError as err:
        _check(err, name)
        # the message names the top-level key that was changed (segments / indicators / name)
        assert str(path[0]) in str(err) or "<root>" in str(err), (path, str(err))
        return
    _runs(recipe)


@fuzz(40)
@given(blob=st.one_of(st.text(max_size=200).map(str.encode), st.binary(max_size=200)))
def test_arbitrary_bytes_as_a_recipe_file(tmp_path: Path, blob: bytes) -> None:
    path = tmp_path / "recipe.toml"
    path.write_bytes(blob)
    try:
        _runs(load_recipe(path))
    except RecipeError as err:
        _check(err, str(path))
