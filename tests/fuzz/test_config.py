"""Fuzz: the daemon configuration (``rtmd.daemon.config``) refuses every bad file with a ConfigError naming the key.

Three sources: arbitrary text (TOML or not) read from a file by ``load_config``; arbitrary TOML
structures into ``parse_config``; the shipped example with one node replaced by an arbitrary
value or removed. Plus arbitrary ``RTMD_*`` environment overrides. The property each time:
either a valid :class:`DaemonConfig` or a :class:`ConfigError` whose message is non-empty and
names the file and (for a validation error) each bad key as a dotted path.
"""
from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from rtmd.daemon.config import ConfigError, DaemonConfig, load_config, parse_config
from tests.fuzz.conftest import assert_clear, fuzz
from tests.fuzz.mutation import mutated_document, to_toml, toml_values

EXAMPLE = tomllib.loads(resources.files("rtmd.data").joinpath("config/example.toml").read_text())
SECTIONS = tuple(DaemonConfig.model_fields)
#: A validation error line: two spaces, a dotted key path (or <root>), a colon, the reason.
ERROR_LINE = re.compile(r"^  \S.*?: \S")


def _check_validation_message(err: ConfigError, source: str) -> None:
    msg = str(err)
    assert_clear(err, source)
    lines = msg.splitlines()
    if lines[0].endswith(f"invalid configuration {source}:"):   # a validation error: one line per bad key
        assert len(lines) >= 2, msg
        assert all(ERROR_LINE.match(line) for line in lines[1:]), msg


@fuzz(60)
@given(blob=st.one_of(st.text(max_size=200).map(str.encode), st.binary(max_size=200)))
def test_arbitrary_text_is_a_config_or_a_config_error(tmp_path: Path, blob: bytes) -> None:
    path = tmp_path / "rtmd.toml"
    path.write_bytes(blob)
    try:
        load_config(path, env={})
    except ConfigError as err:
        _check_validation_message(err, str(path))


def test_unreadable_and_binary_files_are_config_errors(tmp_path: Path) -> None:
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00[station]\n")
    for p in (tmp_path / "missing.toml", tmp_path, tmp_path / "bin.toml"):
        try:
            load_config(p, env={})
        except ConfigError as err:
            assert_clear(err, str(p))
        else:
            raise AssertionError(f"{p} accepted")


@fuzz(80)
@given(data=st.dictionaries(st.one_of(st.sampled_from(SECTIONS), st.text(max_size=8)),
                            st.one_of(toml_values, st.dictionaries(st.text(max_size=12), toml_values, max_size=4)),
                            max_size=5))
def test_arbitrary_structures_are_a_config_or_a_config_error(data: dict) -> None:
    try:
        parse_config(data, source="fuzz.toml")
    except ConfigError as err:
        _check_validation_message(err, "fuzz.toml")


@fuzz(120)
@given(case=mutated_document(EXAMPLE))
def test_one_bad_node_of_the_example_is_named(case: tuple[dict, tuple]) -> None:
    doc, path = case
    try:
        parse_config(doc, source="example.toml")
    except ConfigError as err:
        _check_validation_message(err, "example.toml")
        # the message names the mutated section (cross-checks name both sections involved)
        assert str(path[0]) in str(err), (path, str(err))


@fuzz(40)
@given(doc=mutated_document(EXAMPLE).map(lambda c: c[0]))
def test_the_toml_round_trip_of_a_mutation_loads_the_same(tmp_path: Path, doc: dict) -> None:
    """The file path gives the same verdict as the dict path (the reader adds nothing, loses nothing)."""
    path = tmp_path / "m.toml"
    path.write_text(to_toml(doc))
    try:
        expected: object = parse_config(doc, source=str(path), base=path.resolve().parent)
    except ConfigError as err:
        expected = str(err)
    try:
        got: object = load_config(path, env={})
    except ConfigError as err:
        got = str(err)
    assert got == expected


@fuzz(60)
@given(env=st.dictionaries(
    st.builds(lambda a, b: f"RTMD_{a}__{b}", st.one_of(st.sampled_from(SECTIONS), st.text("ABCZ_", max_size=6)),
              st.one_of(st.sampled_from(["PORT", "ENABLED", "HORIZON", "TIME_SCALE", "BACKEND"]),
                        st.text("ABCZ_", max_size=6))),
    st.text(max_size=20).filter(lambda s: "\x00" not in s), max_size=3))
def test_arbitrary_environment_overrides(env: dict[str, str]) -> None:
    try:
        parse_config(EXAMPLE, source="example.toml", env=env)
    except ConfigError as err:
        assert_clear(err)
        assert "example.toml" in str(err) or "environment override" in str(err), str(err)
