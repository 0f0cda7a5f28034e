"""The control table as data and the unit codecs."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cadel import units
from cadel.errors import ConfigError
from cadel.hardware import xl430


def test_items_do_not_overlap_and_eeprom_is_below_64():
    prev_end = 0
    for it in xl430.CONTROL_TABLE:
        assert it.address >= prev_end, it.name
        prev_end = it.end
        assert (it.area is xl430.Area.EEPROM) == (it.address < 64)
        assert it.size in (1, 2, 4)
    assert prev_end <= xl430.TABLE_SIZE


def test_fact_sheet_rows():
    rows = {
        "model_number": (0, 2, 1060),
        "shutdown": (63, 1, 52),
        "present_load": (126, 2, None),
        "position_p_gain": (84, 2, 640),
        "bus_watchdog": (98, 1, 0),
        "indirect_address_29": (578, 2, 634),
        "indirect_data_56": (661, 1, 0),
    }
    for name, (addr, size, default) in rows.items():
        it = xl430.item(name)
        assert (it.address, it.size, it.default) == (addr, size, default)
    with pytest.raises(ConfigError, match="no item 'nope'"):
        xl430.item("nope")


def test_gain_conversions():
    assert xl430.position_p_gain_from_table(640) == 640 / 128
    assert xl430.position_d_gain_from_table(4000) == 4000 / 16
    assert xl430.position_i_gain_from_table(65536) == 1.0
    assert xl430.feedforward_gain_from_table(8) == 2.0
    assert (
        xl430.gain_to_table("velocity_p_gain", xl430.gain_from_table("velocity_p_gain", 100)) == 100
    )


@given(st.integers(-(2**31), 2**31 - 1))
def test_signed_round_trip(v):
    assert xl430.to_signed(xl430.to_unsigned(v, 4), 4) == v
    assert xl430.decode_value(xl430.encode_value(v, 4), signed=True) == v


def test_si_codecs():
    assert xl430.ticks_to_rad(2048 + 1024, zero_tick=xl430.CENTER_TICK) == pytest.approx(
        math.pi / 2
    )
    assert xl430.velocity_units_to_rad_s(265) == pytest.approx(265 * 0.229 * 2 * math.pi / 60)
    assert xl430.pwm_to_volts(885, 12.0) == pytest.approx(12.0)
    assert xl430.voltage_units_to_v(120) == pytest.approx(12.0)
    assert xl430.v_to_voltage_units(11.1) == 111
    assert xl430.load_to_fraction(-500) == -0.5 and xl430.fraction_to_load(2.0) == 1000
    assert xl430.accel_units_to_rad_s2(1) == pytest.approx(214.577 * 2 * math.pi / 3600)
    assert xl430.rad_s2_to_accel_units(xl430.accel_units_to_rad_s2(37)) == 37
    assert xl430.profile_ms_to_s(250) == 0.25 and xl430.s_to_profile_ms(0.25) == 250
    assert xl430.return_delay_s(250) == pytest.approx(500e-6)
    assert xl430.watchdog_s(5) == pytest.approx(0.1)
    assert pytest.approx(2 * math.pi / 4096) == units.RAD_PER_TICK
