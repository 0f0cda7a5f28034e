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


def test_encoders_invert_the_decoders_with_the_e_manual_unit_facts():
    """xl430-protocol2.md: 0.229 rpm per velocity unit, 4096 pulses/rev (0.088 deg per
    pulse), 0.1 V, 885 = 100 % PWM (0.113 % per unit), 214.577 rev/min^2, 2 us Return
    Delay Time, 20 ms Bus Watchdog, 0.1 % load, 1 ms time-based profile."""
    two_pi = 2.0 * math.pi
    for k in (1, 131, 1023, -265):
        rad_s = k * 0.229 * two_pi / 60.0  # k x 0.229 rpm
        assert xl430.rad_s_to_velocity_units(rad_s) == k
    for k in (1, 1000, 4095):
        rad = math.radians(k * 0.088)  # the rounded 0.088 deg: within 0.2 %
        assert abs(xl430.rad_to_ticks(rad) - k) <= max(1, 0.002 * k)
    assert xl430.rad_to_ticks(math.pi / 2) == 1024 and xl430.rev_to_ticks(-2.5) == -10240
    for k in (60, 120, 140):
        assert xl430.v_to_voltage_units(k * 0.1) == k
        assert xl430.v_to_voltage_units(xl430.voltage_units_to_v(k)) == k
    for k in (1, 300, 885):
        assert xl430.duty_to_pwm(k * 0.113 / 100.0) == k
    assert xl430.duty_to_pwm(1.0) == 885
    for k in (1, 10, 100):
        accel = xl430.rev_min2_to_rad_s2(k * 214.577)
        assert xl430.rad_s2_to_accel_units(accel) == k
        assert xl430.rad_s2_to_accel_units(xl430.accel_units_to_rad_s2(k)) == k
    assert xl430.s_to_return_delay_units(500e-6) == 250  # the factory 250 = 500 us
    assert xl430.s_to_return_delay_units(xl430.return_delay_s(17)) == 17
    assert (
        xl430.s_to_watchdog_units(0.1) == 5 and xl430.s_to_watchdog_units(xl430.watchdog_s(9)) == 9
    )
    assert xl430.fraction_to_load_units(0.5) == 500 and xl430.fraction_to_load_units(-1.5) == -1500
    assert xl430.c_to_temperature_units_exact(-5.0) == -5  # not clipped: a range check sees it
    assert xl430.s_to_profile_ms(xl430.profile_ms_to_s(250)) == 250


def test_session_eeprom_is_the_e_manual_encoding_of_a_session_mode():
    """Operating Mode 16 = PWM, 4 = Extended Position; Drive Mode bit 0 = reverse, bit 2 =
    time-based profile; PWM Limit 885 = 100 % (0.8 -> 708)."""
    assert xl430.session_eeprom("pwm", -1, 0.8) == {
        "return_delay_time": 0,
        "drive_mode": 0x01,
        "operating_mode": 16,
        "pwm_limit": 708,
    }
    e = xl430.session_eeprom("profile", 1, 1.0)
    assert (e["drive_mode"], e["operating_mode"], e["pwm_limit"]) == (0x04, 4, 885)
    e = xl430.session_eeprom("position-stream", -1, 0.5)
    assert (e["drive_mode"], e["operating_mode"], e["pwm_limit"]) == (0x01, 4, 442)
    with pytest.raises(ConfigError, match="session mode must be one of"):
        xl430.session_eeprom("velocity", 1, 0.5)
    with pytest.raises(ConfigError, match="pwm_limit must be"):
        xl430.session_eeprom("pwm", 1, 1.2)


def test_a_measured_divisor_changes_the_table_values_a_design_needs():
    """A servo that divides KPP(TBL) by 256 (BAM's XL330) needs twice the table value of
    the e-manual's /128 for the same gain: K_p = 20 V/rad at 12 V is KPP 2.2626 counts
    per tick (20 * 2 pi / 4096 * 885 / 12): 289.6 -> 290 over 128, 579.2 -> 579 over 256."""
    emanual = xl430.position_gains_from_pid(20.0, 0.0, 0.0, 12.0)
    measured = xl430.position_gains_from_pid(
        20.0, 0.0, 0.0, 12.0, divisors={"position_p_gain": 256}
    )
    assert emanual.table["position_p_gain"] == 290
    assert measured.table["position_p_gain"] == 579
    assert measured.divisors["position_p_gain"] == 256
    assert "table 579 / 256" in measured.lines()[0]
    assert xl430.gain_from_table("position_p_gain", 579, 256) == pytest.approx(579 / 256)


def test_a_session_converts_its_pid_with_the_scenarios_servo_divisors():
    from cadel.config import load_scenario
    from cadel.session import prepare_session

    ov = ["session.mode=position-stream"]
    base = prepare_session(load_scenario(overrides=ov)).setup.position_gains
    doubled = prepare_session(
        load_scenario(overrides=[*ov, "device.servo.position_p_gain_divisor=256"])
    ).setup.position_gains
    assert base is not None and doubled is not None
    assert abs(doubled["position_p_gain"] - 2 * base["position_p_gain"]) <= 1
    assert doubled["position_d_gain"] == base["position_d_gain"]


def test_a_bad_servo_divisor_names_the_field():
    from cadel.config import load_scenario

    with pytest.raises(ConfigError) as err:
        load_scenario(overrides=["device.servo.position_p_gain_divisor=0"])
    assert str(err.value).startswith("device.servo.position_p_gain_divisor must be >= 1")
