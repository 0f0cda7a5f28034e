"""Homing calibration: how the servos' encoder ticks map to the elbow angle.

Why it exists (``../shared/reference/xl430-protocol2.md``, "The turn count is lost at
power-off"): an XL430 knows its output shaft only within one turn after power-up, and
the Present Position is also re-based within one turn whenever Torque Enable or the
Operating Mode changes.  The device's motion spans about 4.9 output turns, so the
encoders alone cannot establish the elbow angle at the start of a session.  Taking
"wherever the arm rests" as the zero pose (what cadel did before) lets a session move
the arm outside the range of motion while every monitor reads a safe angle.

The procedure (``cadel calibrate``):

1. the therapist puts the forearm at a known elbow angle (measured, e.g. with a
   goniometer; by default the device's zero pose ``device.cable.zero_elbow_angle_deg``);
2. cadel configures the servos as a session would (torque off), reads each Present
   Position, and stores ``zero_ticks`` (the Present Position at motor angle 0 in the
   servo's present multi-turn frame) with the single-turn reading at that pose;
3. it writes a random *power token* into a RAM item of every servo that nothing else
   uses (:data:`POWER_TOKEN_ITEM`, Indirect Address 56).  RAM returns to its defaults
   at power-up and on REBOOT, so a token that no longer reads back means the servo lost
   power and its turn count: the calibration is then stale.

Every session start checks the file against the servos (IDs, mounting, geometry
fingerprint, Homing Offset, power token, age), tracks each re-basing of Present
Position the host itself causes (torque and mode writes, read before and after), and
writes the updated frame back atomically after each one, so the next session knows
it.  What the host cannot see is a third program (e.g. DYNAMIXEL Wizard) toggling the
torque between sessions: re-run ``cadel calibrate`` after using one.  The start-pose
plausibility checks of the session (motor agreement, the pose held and the holding
effort against the gravity model) are the second line of defence.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import secrets
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from cadel.errors import CadelError
from cadel.io import atomic_write_text

#: Format tag of a calibration file.
CALIBRATION_FORMAT = "cadel-calibration/1"
#: RAM item that carries the power token (Indirect Address 56, 2 bytes, 64..661, default
#: 661; cadel maps nothing there).  Reset to its default at power-up and on REBOOT.
POWER_TOKEN_ITEM = "indirect_address_56"
#: Range of token values (the item's range without its power-up default 661).
TOKEN_RANGE = (64, 660)
#: Oldest calibration a session accepts [s]: cables creep and straps are re-fitted;
#: re-home at least once a day.
MAX_AGE_S = 24 * 3600.0
#: Encoder ticks per output turn.
TICKS_PER_TURN = 4096


class CalibrationError(CadelError):
    """No valid calibration: the session must not start (the message says how to fix it)."""


def recalibrate_hint(scenario_source: str | None = None) -> str:
    """The command that makes a calibration, for error messages."""
    sc = f" {scenario_source}" if scenario_source and scenario_source != "<default>" else ""
    return (
        f"put the forearm at the calibration pose and run 'cadel calibrate{sc} --elbow-deg <angle>'"
    )


def geometry_fingerprint(scenario: Any) -> str:
    """A short hash of everything that maps motor angle to elbow angle.

    The device's cable section, pulley radius, mounting and motor count: a calibration
    made for another geometry must not be used.
    """
    d = scenario.as_dict()["device"]
    key = {
        "cable": d["cable"],
        "pulley_radius_m": d["pulley"]["radius_m"],
        "motor_mounting": d["motor_mounting"],
        "n_motors": d["n_motors"],
    }
    text = json.dumps(key, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def new_token() -> int:
    """A random power token (never the item's power-up default)."""
    lo, hi = TOKEN_RANGE
    return lo + secrets.randbelow(hi - lo + 1)


@dataclass(frozen=True)
class ServoCalibration:
    """One servo's entry.

    Attributes
    ----------
    id : int
    zero_ticks : int
        Present Position [tick] at motor angle 0, in the servo's present multi-turn
        frame (updated whenever the host re-bases that frame).
    single_turn_ticks : int
        Present Position modulo one turn at the calibration pose (a re-calibration at
        the same pose must read it again, within the cable's creep).
    homing_offset : int
        Homing Offset (EEPROM) at calibration; a change shifts Present Position.
    token : int
        The power token written into :data:`POWER_TOKEN_ITEM`.
    """

    id: int
    zero_ticks: int
    single_turn_ticks: int
    homing_offset: int
    token: int


@dataclass(frozen=True)
class Calibration:
    """A calibration file's content (see the module docstring)."""

    created_utc: str
    updated_utc: str
    elbow_angle_rad: float
    fingerprint: str
    mount_signs: tuple[int, ...]
    servos: tuple[ServoCalibration, ...]
    port: str = ""
    note: str = ""
    rebasing: bool = False

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(s.id for s in self.servos)

    @property
    def zero_ticks(self) -> tuple[int, ...]:
        return tuple(s.zero_ticks for s in self.servos)

    def age_s(self, now: _dt.datetime | None = None) -> float:
        """Seconds since the calibration was made."""
        now = now or _dt.datetime.now(_dt.UTC)
        return (now - _dt.datetime.fromisoformat(self.created_utc)).total_seconds()

    def with_zero_ticks(self, zero_ticks: tuple[int, ...]) -> Calibration:
        """A copy whose frames are re-based (``updated_utc`` now, not re-basing)."""
        servos = tuple(
            ServoCalibration(s.id, int(z), s.single_turn_ticks, s.homing_offset, s.token)
            for s, z in zip(self.servos, zero_ticks, strict=True)
        )
        return Calibration(
            self.created_utc,
            _now(),
            self.elbow_angle_rad,
            self.fingerprint,
            self.mount_signs,
            servos,
            self.port,
            self.note,
            False,
        )

    def marked_rebasing(self) -> Calibration:
        """A copy that says "the servos are being re-based": written before torque or mode
        writes, replaced after them; a file left like this (the host died in between) is
        refused."""
        return Calibration(
            self.created_utc,
            _now(),
            self.elbow_angle_rad,
            self.fingerprint,
            self.mount_signs,
            self.servos,
            self.port,
            self.note,
            True,
        )

    # -------------------------------------------------------------- file I/O
    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["format"] = CALIBRATION_FORMAT
        d["elbow_angle_deg"] = math.degrees(self.elbow_angle_rad)
        return d

    def save(self, path: str | Path) -> Path:
        """Write the file atomically (a crash leaves the previous complete file).

        Raises :class:`CalibrationError` if it cannot be written.
        """
        p = Path(path)
        try:
            atomic_write_text(p, json.dumps(self.to_dict(), indent=2) + "\n")
        except OSError as err:
            raise CalibrationError(f"calibration file {p} cannot be written: {err}") from err
        return p

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration file; :class:`CalibrationError` if missing or malformed."""
        p = Path(path)
        try:
            raw = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise CalibrationError(f"no calibration file at {p}") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CalibrationError(f"calibration file {p} cannot be read: {err}") from err
        try:
            if raw.get("format") != CALIBRATION_FORMAT:
                raise ValueError(
                    f"format must be {CALIBRATION_FORMAT!r}, got {raw.get('format')!r}"
                )
            servos = tuple(
                ServoCalibration(
                    int(s["id"]),
                    int(s["zero_ticks"]),
                    int(s["single_turn_ticks"]),
                    int(s["homing_offset"]),
                    int(s["token"]),
                )
                for s in raw["servos"]
            )
            cal = cls(
                str(raw["created_utc"]),
                str(raw["updated_utc"]),
                float(raw["elbow_angle_rad"]),
                str(raw["fingerprint"]),
                tuple(int(v) for v in raw["mount_signs"]),
                servos,
                str(raw.get("port", "")),
                str(raw.get("note", "")),
                bool(raw.get("rebasing", False)),
            )
            if _dt.datetime.fromisoformat(cal.created_utc).tzinfo is None:
                raise ValueError(f"created_utc must carry a time zone, got {cal.created_utc!r}")
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise CalibrationError(f"calibration file {p} is malformed: {err}") from err
        if not math.isfinite(cal.elbow_angle_rad):
            raise CalibrationError(f"calibration file {p} is malformed: elbow angle not finite")
        return cal


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat()


def make_calibration(
    *,
    ids: tuple[int, ...],
    mount_signs: tuple[int, ...],
    present_ticks: tuple[int, ...],
    homing_offsets: tuple[int, ...],
    tokens: tuple[int, ...],
    elbow_angle_rad: float,
    motor_angle_rad: float,
    rad_per_tick: float,
    fingerprint: str,
    port: str = "",
    note: str = "",
) -> Calibration:
    """The calibration of servos reading ``present_ticks`` at a known elbow angle.

    ``motor_angle_rad`` is the motor angle of that elbow angle (the geometry's
    ``motor_angle(elbow_angle_rad)``), so ``zero_ticks = present - motor_angle / rad_per_tick``.
    """
    now = _now()
    servos = tuple(
        ServoCalibration(
            int(i),
            int(round(p - motor_angle_rad / rad_per_tick)),
            int(p) % TICKS_PER_TURN,
            int(h),
            int(t),
        )
        for i, p, h, t in zip(ids, present_ticks, homing_offsets, tokens, strict=True)
    )
    return Calibration(
        now, now, float(elbow_angle_rad), fingerprint, tuple(mount_signs), servos, port, note
    )


def check_calibration(
    cal: Calibration,
    *,
    ids: tuple[int, ...],
    mount_signs: tuple[int, ...],
    fingerprint: str,
    tokens_read: tuple[int, ...],
    homing_offsets_read: tuple[int, ...],
    path: str | Path,
    hint: str,
    now: _dt.datetime | None = None,
) -> None:
    """Raise :class:`CalibrationError` (with the fix) unless ``cal`` is valid now."""
    where = f"the calibration {path}"
    if cal.rebasing:
        raise CalibrationError(
            f"{where} was left while the servos' Present Position was being re-based (the host "
            f"stopped between a torque change and the file update), so the turn count is not "
            f"known; {hint}"
        )
    if cal.ids != tuple(ids):
        raise CalibrationError(
            f"{where} is for servo ids {list(cal.ids)}, the session uses {list(ids)}; {hint}"
        )
    if cal.mount_signs != tuple(mount_signs):
        raise CalibrationError(
            f"{where} was made with motor mounting signs {list(cal.mount_signs)}, the scenario has "
            f"{list(mount_signs)}; {hint}"
        )
    if cal.fingerprint != fingerprint:
        raise CalibrationError(
            f"{where} was made for another cable geometry (fingerprint {cal.fingerprint}, the "
            f"scenario's is {fingerprint}); {hint}"
        )
    age = cal.age_s(now)
    if age > MAX_AGE_S or age < -60.0:
        raise CalibrationError(
            f"{where} is stale: made {age / 3600:.1f} h ago, a session accepts at most "
            f"{MAX_AGE_S / 3600:g} h; {hint}"
        )
    for s, tok, hoff in zip(cal.servos, tokens_read, homing_offsets_read, strict=True):
        if hoff != s.homing_offset:
            raise CalibrationError(
                f"servo {s.id}'s Homing Offset is {hoff}, it was {s.homing_offset} at the "
                f"calibration (it shifts Present Position); {hint}"
            )
        if tok != s.token:
            raise CalibrationError(
                f"servo {s.id} lost power or was rebooted since the calibration (its power token "
                f"reads {tok}, expected {s.token}), so its turn count is lost and the elbow angle "
                f"cannot be established; {hint}"
            )


def calibrate_bus(
    bus: Any,
    scenario: Any,
    model: Any,
    elbow_angle_rad: float,
    *,
    path: str | Path | None = None,
    previous: Calibration | None = None,
    max_repeat_error_rad: float = math.radians(3.0),
    force: bool = False,
    note: str = "",
) -> Calibration:
    """Calibrate servos on an open bus (torque off) with the forearm at a known elbow angle.

    Parameters
    ----------
    bus : DynamixelBus
        Opened with the session's setup (so the frames are those a session meets).
    scenario, model : Scenario, DeviceModel
        For the geometry (fingerprint, motor angle of the pose).
    elbow_angle_rad : float
        The elbow angle the forearm is at [rad] (measured).
    path : path, optional
        Where to write the calibration (atomically); None: not written.
    previous : Calibration, optional
        The last calibration at the same pose: its single-turn readings must repeat
        within ``max_repeat_error_rad`` of elbow angle, unless ``force`` (an arm placed
        at another pose than the one claimed shows up here, unless the error is close
        to a whole turn of the pulley).

    Returns
    -------
    Calibration
    """
    from cadel import units

    lo, hi = model.range_of_motion_rad
    if not (math.isfinite(elbow_angle_rad) and lo - 1e-9 <= elbow_angle_rad <= hi + 1e-9):
        raise CalibrationError(
            f"the calibration pose must lie inside the patient's range of motion "
            f"[{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg, got "
            f"{math.degrees(elbow_angle_rad):.1f} deg"
        )
    setup = bus.setup
    present = bus.present_ticks()
    theta = float(model.geometry.motor_angle(elbow_angle_rad))
    if (
        previous is not None
        and not force
        and abs(previous.elbow_angle_rad - elbow_angle_rad) < 1e-9
    ):
        _, J, _, _ = model.geometry.motor_angle_derivatives(elbow_angle_rad)
        for s, p in zip(previous.servos, present, strict=False):
            d = (p - s.single_turn_ticks) % TICKS_PER_TURN
            d = min(d, TICKS_PER_TURN - d)
            err = d * units.RAD_PER_TICK / abs(float(J))
            if err > max_repeat_error_rad:
                raise CalibrationError(
                    f"servo {s.id} reads {math.degrees(err):.1f} deg of elbow angle away from its "
                    f"last calibration at {math.degrees(elbow_angle_rad):.1f} deg: is the forearm "
                    "really at that pose?  Check it, then repeat with --force"
                )
    tokens = tuple(new_token() for _ in setup.ids)
    bus.write_tokens(tokens)
    cal = make_calibration(
        ids=tuple(setup.ids),
        mount_signs=tuple(setup.mount_signs),
        present_ticks=present,
        homing_offsets=bus.homing_offsets(),
        tokens=tokens,
        elbow_angle_rad=elbow_angle_rad,
        motor_angle_rad=theta,
        rad_per_tick=units.RAD_PER_TICK,
        fingerprint=geometry_fingerprint(scenario),
        port=str(getattr(bus, "port_name", "")),
        note=note,
    )
    bus.frame_is_current()
    if path is not None:
        cal.save(path)
    return cal
