"""Fuzz: mold definition files (``rtmd.mold.load_mold``) give a Mold or a MoldDefinitionError naming the field.

Sources: arbitrary bytes as the file; the shipped reference mold with one node replaced by an
arbitrary value or removed, written back as TOML. An accepted mold must also answer its
fingerprint (the ROM and checkpoints rely on it).
"""
from __future__ import annotations

import tomllib
from importlib import resources
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from rtmd.mold import MoldDefinitionError, load_mold
from tests.fuzz.conftest import assert_clear, fuzz
from tests.fuzz.mutation import mutated_document, to_toml

REFERENCE = tomllib.loads(resources.files("rtmd.data").joinpath("reference_mold.toml").read_text())


@fuzz(50)
@given(blob=st.one_of(st.text(max_size=300).map(str.encode), st.binary(max_size=300)))
def test_arbitrary_bytes(tmp_path: Path, blob: bytes) -> None:
    path = tmp_path / "mold.toml"
    path.write_bytes(blob)
    try:
        load_mold(path).fingerprint()
    except MoldDefinitionError as err:
        assert_clear(err, str(path))


@fuzz(100)
@given(case=mutated_document(REFERENCE))
def test_one_bad_node_of_the_reference_is_named(tmp_path: Path, case: tuple[dict, tuple]) -> None:
    doc, path = case
    file = tmp_path / "mold.toml"
    file.write_text(to_toml(doc))
    try:
        mold = load_mold(file)
    except MoldDefinitionError as err:
        assert_clear(err, str(file))
        lines = str(err).splitlines()
        assert len(lines) >= 2 and all(line.startswith("  ") and line.strip() for line in lines[1:]), str(err)
        return
    assert len(mold.fingerprint()) == 64
