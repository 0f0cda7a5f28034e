"""XL430-W250-T servos on a pseudo-terminal that the unmodified ``dynamixel-sdk`` talks to.

>>> from cadel.hardware.emulator import Emulator
>>> with Emulator(ids=[1, 2], baud=1_000_000) as emu:       # doctest: +SKIP
...     from dynamixel_sdk import PortHandler, PacketHandler
...     port = PortHandler(emu.port); port.openPort()
...     PacketHandler(2.0).ping(port, 1)
(1060, 0, 0)

Architecture: :class:`~cadel.hardware.pty_transport.PtyTransport` moves bytes,
:class:`~cadel.hardware.protocol.FrameParser` finds packets, this module applies the
Protocol 2.0 rules (addressing, broadcast, status return level, return delay, sync/bulk
ordering, fast reads) to a list of :class:`~cadel.hardware.servo.EmulatedServo`, and
:class:`~cadel.hardware.physics.PlantPhysics` moves the motors with
:mod:`cadel.model` (one implementation of the physics).

Time: one background thread advances the simulated clock with the wall clock
(``time.monotonic``) in control periods of 1 ms; a packet is handled at the simulated
time of its arrival.  With ``wire_timing`` each packet also occupies the bus for
10 bits per byte at the baud rate, and each servo waits its Return Delay Time before
answering, so loop rates measured against the emulator approximate a real bus (without
the USB latency of a real adapter).

Baud rate: a pty carries no baud rate, but the host's setting can be read back with
``tcgetattr``; a servo whose Baud Rate(8) does not match the host's rate does not hear
the host (as on a real bus).  If the host's rate cannot be read, every servo hears it.

Fault injection (methods of :class:`Emulator`, callable from any thread): response
faults (:meth:`~Emulator.drop_responses`, :meth:`~Emulator.delay_responses`,
:meth:`~Emulator.corrupt_responses`), bus faults (:meth:`~Emulator.silence`,
:meth:`~Emulator.unplug`), output-stage faults (:meth:`~Emulator.stick_torque`,
:meth:`~Emulator.lose_torque`, :meth:`~Emulator.reverse_leads`) and servo events
(:meth:`~Emulator.raise_hardware_error`, :meth:`~Emulator.set_supply_voltage`,
:meth:`~Emulator.heat`, :meth:`~Emulator.power_cycle`).
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import termios
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from cadel.errors import BusError, ConfigError
from cadel.hardware import protocol as p
from cadel.hardware import xl430
from cadel.hardware.faults import FaultState, check_reads_back, corrupt
from cadel.hardware.physics import PlantPhysics
from cadel.hardware.protocol import ErrorCode, Instruction
from cadel.hardware.pty_transport import PtyTransport
from cadel.hardware.servo import CONTROL_PERIOD_S, EmulatedServo, MotorReading, ThermalParams

#: Largest lag of the simulated clock behind the wall clock [s]; beyond it the clock is
#: re-based (simulated time runs slower instead of jumping).
MAX_CATCH_UP_S = 0.25
#: Default time a servo is deaf after REBOOT [s] (not published; a real XL430 needs
#: some hundreds of ms, kept short so tests stay fast).
DEFAULT_REBOOT_TIME_S = 0.1
#: Longest wait of :meth:`Emulator.unplug` for the emulator thread to release the pty [s].
UNPLUG_TIMEOUT_S = 5.0

_TERMIOS_BAUDS = {
    getattr(termios, f"B{b}"): b
    for b in (9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
              1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000)
    if hasattr(termios, f"B{b}")
}


@dataclass(frozen=True)
class EmulatorOptions:
    """Settings of an :class:`Emulator` (all have defaults).

    Parameters
    ----------
    baud : int
        Baud rate the servos start at [bit/s]; must be one of the XL430's rates
        (:data:`cadel.hardware.xl430.BAUD_RATES`).  57600 is the factory default.
    wire_timing : bool
        Add wire time (10 bits per byte) and Return Delay Time to every answer.
    coupled : bool
        True: the servos wind cables on one forearm (the device); False: independent
        unloaded servos on a bench.
    mount_signs : sequence of int or None
        +1 (normal) or -1 (mirrored) per servo; None: the model's (coupled) or all +1.
    initial_positions : sequence of int or None
        Present Position of each servo at power-up [tick]; None: 2048 each.
    supply_voltage_v : float or None
        Supply voltage [V]; None: the model's.
    reboot_time_s : float
        Time a servo stays deaf after REBOOT [s].
    thermal : ThermalParams
        Thermal model of each servo.
    """

    baud: int = 57_600
    wire_timing: bool = False
    coupled: bool = False
    mount_signs: tuple[int, ...] | None = None
    initial_positions: tuple[int, ...] | None = None
    supply_voltage_v: float | None = None
    reboot_time_s: float = DEFAULT_REBOOT_TIME_S
    thermal: ThermalParams = ThermalParams()


class Emulator:
    """Any number of XL430-W250-T servos on one pty, run by a background thread.

    Parameters
    ----------
    ids : sequence of int
        IDs of the servos, in the order of the plant's motors.
    model : cadel.model.DeviceModel or None
        Physics parameters; None: ``cadel.model.default_device_model()``.
    options : EmulatorOptions or None
        Everything else; keyword arguments override single fields, e.g.
        ``Emulator([1, 2], baud=1_000_000, wire_timing=True)``.

    Examples
    --------
    >>> with Emulator(ids=[1, 2]) as emu:                    # doctest: +SKIP
    ...     print(emu.port)
    /dev/pts/5
    """

    def __init__(self, ids: Sequence[int] = (1,), model: object | None = None,
                 options: EmulatorOptions | None = None, **overrides: object) -> None:
        opts = options or EmulatorOptions()
        if overrides:
            fields = set(EmulatorOptions.__dataclass_fields__)
            bad = sorted(set(overrides) - fields)
            if bad:
                raise ConfigError(f"emulator option must be one of {sorted(fields)}, got {bad[0]!r}")
            conv = {k: (tuple(v) if isinstance(v, list) else v) for k, v in overrides.items()}
            opts = EmulatorOptions(**{**opts.__dict__, **conv})  # type: ignore[arg-type]
        ids = [int(i) for i in ids]
        if not ids or len(set(ids)) != len(ids) or any(not 0 <= i <= 252 for i in ids):
            raise ConfigError(f"emulator ids must be distinct integers 0..252, got {ids}")
        codes = {v: k for k, v in xl430.BAUD_RATES.items()}
        if opts.baud not in codes:
            raise ConfigError(
                f"emulator baud must be one of {sorted(codes)}, got {opts.baud}"
            )
        if model is None:
            from cadel.model import default_device_model

            model = default_device_model()
        self.model = model
        self.options = opts
        n = len(ids)
        signs = opts.mount_signs
        if signs is None:
            signs = tuple(model.mount_signs) if opts.coupled else (1,) * n  # type: ignore[attr-defined]
        positions = opts.initial_positions or (2048,) * n
        if len(positions) != n:
            raise ConfigError(f"initial_positions must hold {n} values, got {len(positions)}")
        self.physics = PlantPhysics(model, n, coupled=opts.coupled, mount_signs=signs)  # type: ignore[arg-type]
        self.servos = [
            EmulatedServo(i, initial_position=int(pos), baud_code=codes[opts.baud],
                          thermal=opts.thermal)
            for i, pos in zip(ids, positions)
        ]
        self.supply_voltage_v = float(
            opts.supply_voltage_v if opts.supply_voltage_v is not None
            else model.supply_voltage_v  # type: ignore[attr-defined]
        )
        self.faults = FaultState()
        self._lock = threading.RLock()
        self._sim_t = 0.0
        self._t0_wall = time.monotonic()
        self._bus_free_wall = 0.0
        self._outbox: list[tuple[float, bytes]] = []
        self._parser = p.FrameParser(max_gap_s=0.0015 if opts.wire_timing else None)
        self._transport: PtyTransport | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._unplugged = False
        self._released = threading.Event()  # set by the thread once it closed the pty
        self.packets_received = 0
        self.packets_sent = 0
        self.error: BaseException | None = None
        self._sense_all(0.0)

    # ---------------------------------------------------------------- lifecycle
    @property
    def port(self) -> str:
        """Device path for the host (``/dev/pts/N``); valid after :meth:`start`.

        After :meth:`unplug` it is the path the adapter had (which no longer exists).
        """
        if self._transport is None:
            raise ConfigError("emulator port is not open; call start() or use it as a context manager")
        return self._transport.port

    def start(self) -> Emulator:
        """Open the pty and start the background thread; return self."""
        if self._thread is not None:
            return self
        self._transport = PtyTransport()
        self._unplugged = False
        self._released.clear()
        self._t0_wall = time.monotonic()
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="cadel-xl430-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the pty."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    def __enter__(self) -> Emulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def run_forever(self) -> None:
        """Start (if needed) and block until :meth:`stop` or KeyboardInterrupt."""
        self.start()
        try:
            while self._thread is not None and self._thread.is_alive():
                self._thread.join(timeout=0.2)
        finally:
            self.stop()
        if self.error is not None:
            raise self.error

    # ---------------------------------------------------------------- inspection
    @property
    def time_s(self) -> float:
        """Simulated time since start [s]."""
        with self._lock:
            return self._sim_t

    def servo(self, dxl_id: int) -> EmulatedServo:
        """The servo that has ID ``dxl_id`` now."""
        with self._lock:
            for s in self.servos:
                if s.id == dxl_id:
                    return s
        raise ConfigError(f"emulator has no servo with id {dxl_id}; ids are {self.ids}")

    @property
    def ids(self) -> list[int]:
        """Present IDs, in plant-motor order."""
        return [s.id for s in self.servos]

    @property
    def elbow_angle_rad(self) -> float:
        """Elbow angle of a coupled emulator [rad] (NaN uncoupled)."""
        with self._lock:
            return self.physics.elbow_angle_rad

    # ----------------------------------------------------------- fault injection
    def drop_responses(self, count: int = 1, servo_id: int | None = None) -> None:
        """Do not send the next ``count`` status packets (of ``servo_id``, or any)."""
        self.faults.add("drop", count, servo_id)

    def delay_responses(self, delay_s: float, count: int = 1, servo_id: int | None = None) -> None:
        """Send the next ``count`` status packets ``delay_s`` late."""
        if not (math.isfinite(delay_s) and delay_s >= 0):
            raise ConfigError(f"delay_s must be a finite number >= 0, got {delay_s!r}")
        self.faults.add("delay", count, servo_id, delay_s)

    def corrupt_responses(self, count: int = 1, servo_id: int | None = None) -> None:
        """Send the next ``count`` status packets with a wrong CRC."""
        self.faults.add("corrupt", count, servo_id)

    def silence(self, servo_id: int, silent: bool = True) -> None:
        """Make a servo stop hearing and answering (a broken data line); it keeps running."""
        self.servo(servo_id)
        with self._lock:
            (self.faults.silent_ids.add if silent else self.faults.silent_ids.discard)(servo_id)

    def raise_hardware_error(self, servo_id: int,
                             bits: int = xl430.HardwareErrorBit.OVERLOAD) -> None:
        """Latch hardware error ``bits`` (Hardware Error Status layout) at the next tick."""
        with self._lock:
            self.servo(servo_id).injected_errors |= int(bits)

    def set_supply_voltage(self, voltage_v: float) -> None:
        """Change the supply voltage of all servos [V] (e.g. a sag)."""
        if not (math.isfinite(voltage_v) and voltage_v >= 0):
            raise ConfigError(f"supply voltage must be a finite number >= 0 V, got {voltage_v!r}")
        with self._lock:
            self.supply_voltage_v = float(voltage_v)

    def heat(self, servo_id: int, delta_c: float) -> None:
        """Raise a servo's temperature by ``delta_c`` [K]; it then cools by the thermal model."""
        with self._lock:
            self.servo(servo_id).temperature_c += float(delta_c)

    def stick_torque(self, servo_id: int, reads_back: str = "on", stuck: bool = True,
                     obeys_goal_pwm: bool = True) -> None:
        """Make a servo's torque impossible to turn off (or, with ``stuck=False``, repair it).

        The servo acknowledges a write of Torque Enable(64) = 0 with a status packet
        without error, but keeps driving its motor:

        * ``reads_back="on"``: the write is not applied; Torque Enable keeps reading 1 and
          the firmware keeps controlling as before (position, velocity or PWM mode).
          As the firmware believes torque is on, the Bus Watchdog keeps running and
          trips as usual (its stop, Goal PWM = 0 and held goals, does stop the motor),
          and EEPROM stays locked.
        * ``reads_back="off"``: a lying servo.  The firmware turns torque off (Torque
          Enable reads 0, Present Position is re-based within one turn, EEPROM unlocks),
          but the output stage keeps applying its last output.  The firmware believes
          torque is off, so the Bus Watchdog does not run and cannot stop it.

        In both cases Goal PWM(100) writes are still stored and obeyed: in PWM mode the
        servo keeps applying the last Goal PWM it had and follows new ones; in the other
        modes the stuck output never exceeds |Goal PWM|.  Writing Goal PWM = 0 stops the
        motor: that is the back-up a host must use.  Present PWM reports the duty really
        applied.  The servo's own error shutdown cannot turn the output off either
        (Hardware Error Status still latches and the alert bit is still sent).

        The fault is in the hardware: it stays through REBOOT and :meth:`power_cycle`
        (which start the servo with torque off and end a latched output).

        Parameters
        ----------
        servo_id : int
            ID of the servo.
        reads_back : {"on", "off"}
            What Torque Enable reads after the host wrote 0.
        obeys_goal_pwm : bool
            False: a welded output stage: the output freezes now, at its present value,
            and neither Goal PWM, nor the torque-off, nor the bus watchdog changes it any
            more (only :meth:`power_cycle`, i.e. cutting the power, ends it).
        stuck : bool
            True: inject the fault; False: repair it.  Repairing does not replay an
            ignored write: a servo that still reads Torque Enable = 1 keeps driving until
            the host writes 0 again, and a latched output stage lets go at once (the
            firmware, which believes torque is off, then outputs 0 V).

        Raises
        ------
        ConfigError
            If there is no servo ``servo_id`` or ``reads_back`` is not "on" or "off".
        """
        mode = self._reads_back(reads_back)
        with self._lock:
            s = self.servo(servo_id)
            s.stick_torque(mode if stuck else None)
            s.output.welded = bool(stuck and not obeys_goal_pwm)
            s.output.welded_pwm = s.pwm_out if s.output.welded else None

    def lose_torque(self, servo_id: int, reads_back: str = "off", lost: bool = True) -> None:
        """Make a servo's output stage deliver 0 V from now on (or, ``lost=False``, recover).

        Models a brown-out of the motor driver in the middle of a motion: the motor is no
        longer driven (it is braked by its back-emf, as with torque off) whatever the
        firmware commands, and Present PWM(124) reads 0, the output really applied.

        * ``reads_back="off"``: the firmware notices and turns torque off: Torque Enable
          reads 0 (Present Position is re-based within one turn, as on every Torque
          Enable change), with no Hardware Error bit and no alert.  The Bus Watchdog then
          stops running.  A host may write Torque Enable = 1 again; it reads 1 but the
          output stays dead until the fault is removed.
        * ``reads_back="on"``: a dead output stage the firmware does not see: Torque
          Enable still reads 1 and Goal PWM keeps its (nonzero) value while Present PWM
          reads 0 and the motor stops.  The Bus Watchdog keeps running.

        Parameters
        ----------
        servo_id : int
            ID of the servo.
        reads_back : {"on", "off"}
            What Torque Enable reads once the output is lost.
        lost : bool
            True: inject the fault; False: the output stage works again and follows the
            firmware at once (with ``"on"`` a servo still at Torque Enable = 1 resumes
            its motion; with ``"off"`` it stays off until the host enables torque).

        Raises
        ------
        ConfigError
            If there is no servo ``servo_id`` or ``reads_back`` is not "on" or "off".
        """
        mode = self._reads_back(reads_back)
        with self._lock:
            self.servo(servo_id).lose_torque(mode if lost else None, self._sim_t)

    def reverse_leads(self, servo_id: int, reversed: bool = True) -> None:
        """Swap (``reversed=True``) or restore the two motor leads of a servo.

        The armature voltage reaching the plant has the opposite sign of the one the
        firmware commands, so the motor turns the wrong way and the position and
        velocity loops have positive feedback (they run away).  The firmware does not
        know: Present PWM still reports its command, while Present Velocity, Present
        Position and Present Load report the real motion.

        Parameters
        ----------
        servo_id : int
            ID of the servo.
        reversed : bool
            True: leads swapped; False: wired correctly.

        Raises
        ------
        ConfigError
            If there is no servo ``servo_id``.
        """
        with self._lock:
            self.servo(servo_id).output.leads_reversed = bool(reversed)

    def power_cycle(self, servo_id: int, off_s: float = 0.0) -> None:
        """Cut a servo's power for ``off_s`` simulated seconds and restore it.

        As on a real XL430 after power-up: RAM items are back to their defaults (Torque
        Enable 0, Bus Watchdog 0, gains, goals), EEPROM items are kept, Hardware Error
        Status and injected errors are cleared, and the multi-turn count is lost:
        Present Position comes back within one turn (0..4095 of the absolute encoder,
        plus Homing Offset), with ``Present Position mod 4096`` unchanged, since the
        encoder angle itself is absolute (ROBOTIS: "the internal turn count will be
        reset when mode is changed or power is turned off").  The encoder is read
        when power returns, so a motion while off is accounted for.

        While off (``off_s > 0``) the servo neither hears nor answers the bus and drives
        0 V (the plant has no open-circuit state); with ``off_s = 0`` it answers at once.
        The REBOOT instruction does the same, deaf for ``reboot_time_s``.  Injected
        hardware faults (:meth:`stick_torque`, :meth:`lose_torque`,
        :meth:`reverse_leads`, :meth:`silence`) stay.

        Parameters
        ----------
        servo_id : int
            ID of the servo.
        off_s : float
            Time without power [s], >= 0.

        Raises
        ------
        ConfigError
            If there is no servo ``servo_id`` or ``off_s`` is not a finite number >= 0.
        """
        if not (math.isfinite(off_s) and off_s >= 0):
            raise ConfigError(f"off_s must be a finite number >= 0, got {off_s!r}")
        with self._lock:
            self.servo(servo_id).power_cycle(self._sim_t, float(off_s))

    @property
    def plugged(self) -> bool:
        """False after :meth:`unplug` (until :meth:`replug`)."""
        with self._lock:
            return not self._unplugged

    def unplug(self) -> None:
        """Pull the USB adapter out: close the pty; the servos keep running.

        The pty's master and the emulator's slave fd are closed, so ``/dev/pts/N``
        disappears and the host's open port is hung up.  What the host then sees
        (measured with pyserial 3.5 on Linux):

        * every dynamixel-sdk ``...TxRx``/``...TxOnly`` call and ``GroupSync*``/
          ``GroupBulk*`` transfer raises ``termios.error: (5, 'Input/output error')``
          (EIO) from ``PortHandler.clearPort`` -> ``Serial.reset_input_buffer`` ->
          ``termios.tcflush``, before anything is written; ``termios.error`` is neither
          an ``OSError`` nor a ``serial.SerialException``.  The SDK leaves
          ``PortHandler.is_using`` set after that exception, so every later call on the
          same ``PortHandler`` returns ``COMM_PORT_BUSY`` (-1000) without raising;
        * plain pyserial ``Serial.read`` raises ``serial.SerialException('device reports
          readiness to read but returned no data (device disconnected or multiple access
          on port?)')`` and ``Serial.write`` raises
          ``serial.SerialException('write failed: [Errno 5] Input/output error')``;
        * re-opening the path (``openPort``/``setBaudRate``) raises
          ``serial.SerialException(2, 'could not open port /dev/pts/N: [Errno 2] No such
          file or directory ...')``; the kernel may later give the number to a new pty.

        The emulator thread keeps simulating: no instruction arrives any more, so every
        servo's Bus Watchdog trips (if armed and torque is on) as on a real bus whose
        host vanished.  Status packets not yet sent are lost.  Returns once the thread
        has closed the pty; does nothing if already unplugged.
        """
        with self._lock:
            if self._unplugged or self._transport is None:  # already out, or never started
                return
            self._unplugged = True
            thread = self._thread
        deadline = time.monotonic() + UNPLUG_TIMEOUT_S
        while (thread is not None and thread is not threading.current_thread()
               and thread.is_alive() and not self._released.is_set()
               and time.monotonic() < deadline):
            self._released.wait(0.05)
        if not self._released.is_set():  # no thread (or a dead one): close it here
            self._release_transport()

    def replug(self) -> str:
        """Plug the adapter back in after :meth:`unplug`; return the new port path.

        A new pty is opened (a re-enumerated adapter may get another name, so read
        :attr:`port` again); the host must open it as after a real replug.  Bus
        Watchdogs that tripped stay tripped (-1) until the host writes 0.  Does nothing
        (and returns :attr:`port`) if not unplugged.
        """
        with self._lock:
            if not self._unplugged:
                return self.port
            if not self._released.is_set():
                self._release_transport()
            self._transport = PtyTransport()
            self._parser = p.FrameParser(max_gap_s=self._parser.max_gap_s)
            self._outbox.clear()
            self._bus_free_wall = 0.0
            self._released.clear()
            self._unplugged = False
            return self._transport.port

    @staticmethod
    def _reads_back(value: object) -> str:
        try:
            return check_reads_back(value)
        except ValueError as err:
            raise ConfigError(str(err)) from None

    # --------------------------------------------------------------- the thread
    def _release_transport(self) -> None:
        """Close the pty of an unplugged emulator and drop what was in flight."""
        with self._lock:
            if self._transport is not None:
                self._transport.close()
            self._outbox.clear()
            self._released.set()

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                with self._lock:
                    tr = None if self._unplugged else self._transport
                    if self._unplugged and not self._released.is_set():
                        self._release_transport()  # closed by this thread: no fd race
                if tr is None:  # unplugged: the servos run on, nobody talks to them
                    self._advance(time.monotonic(), budget_s=0.002)
                    with self._lock:
                        next_tick_w = self._t0_wall + self._sim_t + CONTROL_PERIOD_S
                    self._stop.wait(max(0.0, min(next_tick_w - time.monotonic(), 0.05)))
                    continue
                if tr.wait_readable(0):
                    self._receive(tr.read())
                self._flush(tr)
                # bounded simulation work, so answers never wait for a long catch-up
                self._advance(time.monotonic(), budget_s=0.002)
                self._flush(tr)
                now_w = time.monotonic()
                with self._lock:
                    next_tick_w = self._t0_wall + self._sim_t + CONTROL_PERIOD_S
                    next_send_w = self._outbox[0][0] if self._outbox else math.inf
                timeout = min(next_tick_w, next_send_w, now_w + 0.05) - now_w
                if timeout > 0.0002 and tr.wait_readable(timeout - 0.0001):
                    self._receive(tr.read())
        except BaseException as err:  # surfaced by run_forever / tests
            self.error = err

    def _advance(self, now_w: float, budget_s: float = math.inf) -> None:
        """Run control periods until the simulated clock reaches ``now_w`` or the budget ends.

        If the simulation falls more than :data:`MAX_CATCH_UP_S` behind (a starved thread,
        a slow plant), the clock is re-based: simulated time then runs slower than wall
        time instead of jumping.
        """
        t_start = time.monotonic()
        with self._lock:
            lag = now_w - self._t0_wall - self._sim_t
            if lag > MAX_CATCH_UP_S:
                self._t0_wall += lag - MAX_CATCH_UP_S
            target = now_w - self._t0_wall
            while self._sim_t + CONTROL_PERIOD_S <= target + 1e-9:
                self._tick()
                if time.monotonic() - t_start > budget_s:
                    break

    def _tick(self) -> None:
        t = self._sim_t
        volts = []
        for s in self.servos:
            s.watchdog(t)
            s.supply_voltage_v = self.supply_voltage_v
            s.stall_torque_nm = self.physics.stall_torque_nm(self.supply_voltage_v)
            s.resistance_ohm = self.physics.model.motor.resistance_ohm  # type: ignore[attr-defined]
            v = s.control(t)
            volts.append(max(-self.supply_voltage_v, min(self.supply_voltage_v, v)))
        self.physics.step(volts, CONTROL_PERIOD_S)
        self._sim_t = t + CONTROL_PERIOD_S
        self._sense_all(CONTROL_PERIOD_S)

    def _sense_all(self, dt_s: float) -> None:
        st = self.physics.state()
        for k, s in enumerate(self.servos):
            s.sense(MotorReading(float(st.angle_rad[k]), float(st.speed_rad_s[k]),
                                 float(st.current_a[k]), float(st.torque_nm[k])),
                    self.supply_voltage_v, self._sim_t, dt_s)

    def _flush(self, tr: PtyTransport) -> None:
        now_w = time.monotonic()
        while True:
            with self._lock:
                if not self._outbox or self._outbox[0][0] > now_w:
                    return
                _, data = self._outbox.pop(0)
            tr.write(data)
            self.packets_sent += 1

    def _receive(self, data: bytes) -> None:
        if not data:
            return
        now_w = time.monotonic()
        frames = self._parser.feed(data, now_w)
        if not frames:
            return
        host_baud = self._host_baud()
        with self._lock:
            for frame in frames:
                self.packets_received += 1
                self._dispatch(frame, now_w, host_baud)
            self._outbox.sort(key=lambda item: item[0])

    def _host_baud(self) -> int | None:
        tr = self._transport
        try:
            speed = termios.tcgetattr(tr.fileno())[5] if tr else None
        except termios.error:
            return None
        return _TERMIOS_BAUDS.get(speed)

    # ------------------------------------------------------------ protocol rules
    def _dispatch(self, frame: bytes, now_w: float, host_baud: int | None) -> None:
        now_s = self._sim_t
        listeners = [s for s in self.servos
                     if not s.rebooting(now_s) and s.id not in self.faults.silent_ids
                     and (host_baud is None or s.baud() == host_baud)]
        baud = host_baud or self.options.baud
        wire = self.options.wire_timing
        start_w = max(now_w, self._bus_free_wall) + (len(frame) * 10.0 / baud if wire else 0.0)
        self._bus_free_wall = start_w
        try:
            pkt = p.decode_instruction(frame)
        except p.PacketError:
            target = frame[4] if len(frame) > 4 else None
            for s in listeners:
                if s.id == target:  # a CRC (or layout) error addressed to this servo
                    self._schedule([(s, p.encode_status(p.StatusPacket(s.id, s.error_byte(ErrorCode.CRC))))],
                                   start_w, baud)
            return
        bcast = pkt.id == p.BROADCAST_ID
        targets = [s for s in listeners if bcast or s.id == pkt.id]
        for s in targets:
            s.heard(now_s)
        if not targets:
            return
        replies = self._execute(pkt, targets, bcast, now_s)
        self._schedule(replies, start_w, baud)

    def _schedule(self, replies: list[tuple[EmulatedServo, bytes]], start_w: float, baud: int) -> None:
        t = start_w
        wire = self.options.wire_timing
        for s, data in replies:
            if wire:
                t += s.return_delay_s() + len(data) * 10.0 / baud
            fault = self.faults.take(s.id)
            send_at = t
            if fault is not None:
                if fault.kind == "drop":
                    continue
                if fault.kind == "corrupt":
                    data = corrupt(data)
                elif fault.kind == "delay":
                    send_at += fault.delay_s
            self._outbox.append((send_at, data))
        self._bus_free_wall = max(self._bus_free_wall, t)

    @staticmethod
    def _status(s: EmulatedServo, code: int = ErrorCode.NONE, data: bytes = b"") -> tuple[EmulatedServo, bytes]:
        return s, p.encode_status(p.StatusPacket(s.id, s.error_byte(code), data))

    def _execute(self, pkt: p.InstructionPacket, targets: list[EmulatedServo], bcast: bool,
                 now_s: float) -> list[tuple[EmulatedServo, bytes]]:
        inst, prm = pkt.instruction, pkt.params
        out: list[tuple[EmulatedServo, bytes]] = []

        def answer(s: EmulatedServo, code: int = ErrorCode.NONE, data: bytes = b"",
                   level: int = 2) -> None:
            if not bcast and s.mem[68] >= level:
                out.append(self._status(s, code, data))

        if inst == Instruction.PING:
            for s in sorted(targets, key=lambda s: s.id):
                data = xl430.encode_value(xl430.MODEL_NUMBER, 2) + bytes([xl430.FIRMWARE_VERSION])
                out.append(self._status(s, ErrorCode.NONE, data))  # PING is always answered
            return out
        if inst == Instruction.READ:
            for s in targets:
                try:
                    address, length = p.parse_address_length(prm)
                except p.PacketError:
                    answer(s, ErrorCode.DATA_LENGTH, level=1)
                    continue
                code, data = s.read(address, length)
                answer(s, code, data, level=1)
            return out
        if inst in (Instruction.WRITE, Instruction.REG_WRITE):
            for s in targets:
                try:
                    address, data = p.parse_write(prm)
                except p.PacketError:
                    answer(s, ErrorCode.DATA_LENGTH)
                    continue
                if inst == Instruction.WRITE:
                    code = s.write(address, data, now_s)
                else:
                    code = s.check_write(address, data)
                    if not code:
                        s.fw.registered = (address, data)
                        s.mem[69] = 1
                answer(s, code)
            return out
        if inst == Instruction.ACTION:
            for s in targets:
                if s.fw.registered is None:
                    answer(s, ErrorCode.INSTRUCTION)
                    continue
                address, data = s.fw.registered
                s.fw.registered = None
                s.mem[69] = 0
                code = s.write(address, data, now_s)
                answer(s, code)
            return out
        if inst == Instruction.REBOOT:
            for s in targets:
                answer(s)
                s.reboot(now_s, self.options.reboot_time_s)
            return out
        if inst == Instruction.FACTORY_RESET:
            option = prm[0] if len(prm) == 1 else None
            for s in targets:
                if option not in (0xFF, 0x01, 0x02):
                    answer(s, ErrorCode.DATA_RANGE)
                    continue
                if bcast and option == 0xFF:
                    continue  # ignored by firmware >= 42
                answer(s)
                s.factory_reset(option, now_s)
            return out
        if inst == Instruction.CLEAR:
            for s in targets:
                if prm != p.CLEAR_MULTI_TURN_PARAMS:
                    answer(s, ErrorCode.DATA_RANGE)
                    continue
                answer(s, s.clear_multi_turn(now_s))
            return out
        if inst in (Instruction.SYNC_READ, Instruction.FAST_SYNC_READ):
            if not bcast:
                return out
            try:
                address, length, ids = p.parse_sync_read(prm)
            except p.PacketError:
                return out
            items = [(i, address, length) for i in ids]
            return self._group_read(items, targets, inst == Instruction.FAST_SYNC_READ)
        if inst in (Instruction.BULK_READ, Instruction.FAST_BULK_READ):
            if not bcast:
                return out
            try:
                items = p.parse_bulk_read(prm)
            except p.PacketError:
                return out
            return self._group_read(items, targets, inst == Instruction.FAST_BULK_READ)
        if inst in (Instruction.SYNC_WRITE, Instruction.BULK_WRITE):
            if not bcast:
                return out
            try:
                if inst == Instruction.SYNC_WRITE:
                    address, _, blocks = p.parse_sync_write(prm)
                    writes = [(i, address, d) for i, d in blocks]
                else:
                    writes = p.parse_bulk_write(prm)
            except p.PacketError:
                return out
            by_id = {s.id: s for s in targets}
            for i, address, d in writes:
                if i in by_id:
                    by_id[i].write(address, d, now_s)
            return out
        for s in targets:  # undefined instruction (or Control Table Backup, not emulated)
            answer(s, ErrorCode.INSTRUCTION)
        return out

    def _group_read(self, items: Iterable[tuple[int, int, int]], targets: list[EmulatedServo],
                    fast: bool) -> list[tuple[EmulatedServo, bytes]]:
        """Answers of a sync/bulk read, in the order the IDs were asked."""
        by_id = {s.id: s for s in targets}
        seen: set[int] = set()
        answers: list[tuple[EmulatedServo, int, bytes]] = []
        for i, address, length in items:
            s = by_id.get(i)
            if s is None or i in seen or s.mem[68] < 1:
                continue
            seen.add(i)
            code, data = s.read(address, length)
            if code:
                data = bytes(length)
            answers.append((s, code, data))
        if not answers:
            return []
        if not fast:
            return [self._status(s, code, data) for s, code, data in answers]
        blocks = [p.FastStatusBlock(s.id, s.error_byte(code), data) for s, code, data in answers]
        # one packet for all; its wire time is accounted to the first servo, the other
        # servos' return delays are added by a zero-length pseudo answer each
        packet = p.encode_fast_status(blocks)
        return [(answers[0][0], packet)]


def spawn_emulator_process(
    ids: Sequence[int] = (1, 2),
    *,
    baud: int = 1_000_000,
    wire_timing: bool = True,
    coupled: bool = True,
) -> tuple[subprocess.Popen[str], str]:
    """Run ``cadel emulate`` in its own process; return the process and its port.

    An emulator in another process is what a host program meets on a real bus: it
    keeps running (and its servos' bus watchdogs keep counting) when the host process
    dies, and it does not share the host's interpreter lock.  Stop it with
    ``proc.terminate()``.

    Raises
    ------
    BusError
        If the emulator does not print a pseudo-terminal path.
    """
    cmd = [sys.executable, "-m", "cadel.cli.main", "emulate", "--ids", ",".join(map(str, ids)),
           "--baud", str(int(baud))]
    if wire_timing:
        cmd.append("--wire-timing")
    if coupled:
        cmd.append("--coupled")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # stderr goes to a file, not a pipe nobody reads (a full pipe would block it)
    err = tempfile.TemporaryFile(mode="w+")
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    port = proc.stdout.readline().strip() if proc.stdout is not None else ""
    if not port.startswith("/dev/"):
        proc.kill()
        proc.wait()
        err.seek(0)
        raise BusError(f"cadel emulate printed no port (got {port!r}): {err.read().strip()}")
    return proc, port
