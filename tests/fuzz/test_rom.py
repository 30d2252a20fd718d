"""Fuzz: ROM files (``rtmd.model.rom.load_rom``) give the model or a RomError, never anything else.

The shipped reference ROM pair (``.npz`` arrays + ``.json`` metadata) is damaged one way per
example: the arrays truncated or a byte changed, the metadata truncated, one metadata node
replaced by an arbitrary JSON value or removed. ``load_rom`` must either load (only when the
damage does not matter, e.g. a changed ``created`` text) or raise a RomError naming the file.
"""
from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from rtmd.model.rom import RomError, load_rom
from rtmd.mold import reference_mold
from tests.fuzz.conftest import assert_clear, fuzz
from tests.fuzz.mutation import json_values, mutated_document

DATA = resources.files("rtmd.data")
NPZ = DATA.joinpath("reference_rom.npz").read_bytes()
META_TEXT = DATA.joinpath("reference_rom.json").read_text()
META = json.loads(META_TEXT)
#: The controller's sample time the shipped ROM is checked against, s.
TS_S = float(META["Ts_s"])
MOLD = reference_mold()


def _load(tmp: Path, npz: bytes, meta_text: str) -> None:
    base = tmp / "rom"
    (tmp / "rom.npz").write_bytes(npz)
    (tmp / "rom.json").write_text(meta_text)
    try:
        rom = load_rom(base, mold=MOLD, Ts_s=TS_S)
    except RomError as err:
        assert_clear(err, str(tmp / "rom.npz"), str(tmp / "rom.json"))
        return
    # loaded: the arrays are the shipped ones (the SHA-256 vouches for them)
    assert np.all(np.isfinite(rom.statespace.A))


def test_the_undamaged_pair_loads(tmp_path: Path) -> None:
    _load(tmp_path, NPZ, META_TEXT)
    assert load_rom(tmp_path / "rom", mold=MOLD, Ts_s=TS_S).statespace.A.shape[0] > 0


@fuzz(30)
@given(cut=st.integers(min_value=0, max_value=len(NPZ) - 1))
def test_truncated_arrays(tmp_path: Path, cut: int) -> None:
    _load(tmp_path, NPZ[:cut], META_TEXT)


@fuzz(40)
@given(at=st.integers(min_value=0, max_value=len(NPZ) - 1), byte=st.integers(0, 255))
def test_one_changed_byte_of_the_arrays(tmp_path: Path, at: int, byte: int) -> None:
    damaged = bytearray(NPZ)
    damaged[at] = byte
    _load(tmp_path, bytes(damaged), META_TEXT)


@fuzz(30)
@given(cut=st.integers(min_value=0, max_value=len(META_TEXT) - 1))
def test_truncated_metadata(tmp_path: Path, cut: int) -> None:
    _load(tmp_path, NPZ, META_TEXT[:cut])


@fuzz(150)
@given(case=mutated_document(META, json_values))
def test_one_bad_metadata_node(tmp_path: Path, case: tuple[dict, tuple]) -> None:
    doc, _ = case
    _load(tmp_path, NPZ, json.dumps(doc))


@fuzz(30)
@given(doc=json_values)
def test_arbitrary_json_metadata(tmp_path: Path, doc: object) -> None:
    _load(tmp_path, NPZ, json.dumps(doc))
