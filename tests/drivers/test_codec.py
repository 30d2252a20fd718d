"""The codec against the datasheet's own numbers (io-map.md), derived here by hand."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rtmd.drivers.codec import (
    InputImage,
    bits_to_mask,
    counts_to_currents,
    counts_to_duties,
    decode_image,
    decode_temperatures,
    duties_to_counts,
    encode_temperatures,
    heartbeat_delta,
    int16_to_register,
    mask_to_bits,
    register_to_int16,
)
from rtmd.drivers.station import ChannelStatus, StationValueError
from tests.drivers.contract import expected_channel


@given(st.lists(st.integers(-32768, 32767), min_size=14, max_size=14))
def test_temperature_words_decode_as_the_datasheet_says(counts: list[int]) -> None:
    temps, status = decode_temperatures(counts)
    for k, c in enumerate(counts):
        value, s = expected_channel(c)
        assert status[k] == s
        if s == ChannelStatus.OK:
            assert temps[k] == value
        else:
            assert math.isnan(temps[k])


def test_datasheet_examples() -> None:
    temps, status = decode_temperatures([1805, 32767, -32768, -500, 4000, -501, 4001] + [0] * 7)
    assert temps[0] == 180.5 and status[0] == ChannelStatus.OK
    assert status[1:3] == (ChannelStatus.OPEN, ChannelStatus.SHORT)
    assert status[3:5] == (ChannelStatus.OK, ChannelStatus.OK)          # the range bounds are valid
    assert status[5:7] == (ChannelStatus.OUT_OF_RANGE, ChannelStatus.OUT_OF_RANGE)


@given(st.integers(-32768, 32767))
def test_int16_register_words_match_twos_complement(value: int) -> None:
    word = int(int16_to_register(value))
    assert word == struct.unpack("<H", struct.pack("<h", value))[0]
    assert int(register_to_int16(word)) == value


def test_register_range_is_checked() -> None:
    with pytest.raises(StationValueError):
        register_to_int16(65536)
    with pytest.raises(StationValueError):
        int16_to_register(32768)


def test_station_encoding_of_temperatures() -> None:
    c = encode_temperatures([180.5, math.nan, -60.0, 5000.0, -50.0, 400.04, -49.96])
    assert c.tolist() == [1805, 32767, -32768, 32766, -500, 4000, -500]


@given(st.integers(0, 10000))
def test_duty_counts_round_trip(count: int) -> None:
    duty = float(counts_to_duties(count))
    assert duty == count / 10000
    assert int(duties_to_counts(duty)) == count


def test_duty_limits_refused() -> None:
    with pytest.raises(StationValueError):
        counts_to_duties(10001)
    with pytest.raises(StationValueError):
        duties_to_counts(1.00001)
    assert duties_to_counts([0.123456]).tolist() == [1235]   # 0.01 % per count, nearest


@given(st.integers(0, 65535))
def test_currents_scale(count: int) -> None:
    assert float(counts_to_currents(count)) == count / 100


@given(st.integers(0, 0xFFFF))
def test_fault_mask_bits(mask: int) -> None:
    bits = mask_to_bits(mask, 16)
    assert all(bits[k] == bool(mask & (1 << k)) for k in range(16))
    assert bits_to_mask(bits.tolist()) == mask


def test_heartbeat_wrap() -> None:
    assert heartbeat_delta(0, 65535) == 1
    assert heartbeat_delta(5, 3) == 2
    assert heartbeat_delta(3, 5) == 65534


def test_image_decodes_mask_and_flags() -> None:
    counts = (1000,) * 14
    img = InputImage(counts, fault_mask=0b100, current_counts=(250,) * 20, heartbeat=7,
                     watchdog_tripped=True, contactor_closed=False, estop_pressed=True, enabled=False)
    snap = decode_image(img, received_at=3.0)
    # channel 3 has a valid-looking value but the station flags it: not trusted
    assert snap.status[2] == ChannelStatus.OUT_OF_RANGE and math.isnan(snap.temperatures_c[2])
    assert np.all(snap.temperatures_c[[0, 1, 3]] == 100.0)
    assert np.all(snap.currents_a == 2.5)
    assert (snap.heartbeat, snap.watchdog_tripped, snap.contactor_closed, snap.estop_pressed) == (7, True, False, True)
    assert snap.valid_mask().sum() == 13


def test_image_validation_names_field() -> None:
    with pytest.raises(StationValueError, match="temperature"):
        InputImage((0,) * 13, 0, (0,) * 20, 0, False, False, False)
    with pytest.raises(StationValueError, match="heartbeat"):
        InputImage((0,) * 14, 0, (0,) * 20, 70000, False, False, False)
