"""XL430-W250-T servos on a pseudo-terminal that the unmodified ``dynamixel-sdk`` talks to.

>>> from cadel.hardware.emulator import Emulator
>>> with Emulator(ids=[1, 2], baud=1_000_000) as emu:       # doctest: +SKIP
...     from dynamixel_sdk import PortHandler, PacketHandler
...     port = PortHandler(emu.port); port.openPort()
...     PacketHandler(2.0).ping(port, 1)
(1060, 0, 0)

Architecture: :class:`~cadel.hardware.pty_transport.PtyTransport` moves bytes,
:class:`~cadel.hardware.protocol.FrameParser` finds packets,
:mod:`~cadel.hardware.packet_rules` applies the Protocol 2.0 rules (addressing,
broadcast, status return level, sync/bulk ordering, fast reads) to a list of
:class:`~cadel.hardware.emulated_servo.EmulatedServo`, this module runs them in time (the
thread, the clock, wire timing and Return Delay Time, fault injection), and
:class:`~cadel.hardware.physics.PlantPhysics` moves the motors with
:mod:`cadel.model` (one implementation of the physics).

Time: in real-time mode (the default) one background thread advances the simulated
clock with the wall clock (``time.monotonic``) in control periods of 1 ms; a packet is
handled at the simulated time of its arrival.  Wire timing is on by default
(``wire_timing=False`` for an ideal, instant bus): each packet occupies the bus for 10
bits per byte at the baud rate, and each servo waits its Return Delay Time before
answering, so loop rates measured against the emulator approximate a real bus (without
the USB latency of a real adapter).

Real-time factor: a busy machine cannot always run the servos' 1 ms periods as fast as
the wall clock; the simulated clock then falls behind and is re-based
(:data:`MAX_CATCH_UP_S`): emulated time runs slower than wall time, and with it every
profile, Bus Watchdog, overload and thermal time of the emulated servos.  The emulator
measures emulated seconds per wall second over the last second
(:attr:`Emulator.real_time_factor`, :class:`RealTimeMonitor`), warns on stderr once each
time it drops below :data:`RTF_WARN_BELOW` (0.9), and shows it to the host in a
vendor-free register of every servo, read with a plain READ (no Indirect Address):

======  ====  ===========================================================================
Addr    Size  Emulator Real-Time Factor (R, unsigned, 0.001 per unit; not an XL430 item)
======  ====  ===========================================================================
160     2     1000 = real time, 450 = 0.45x; 0 = not measured yet (the first second);
              65535 = lock-step mode (the host's clock drives the emulated time)
======  ====  ===========================================================================

The XL430's control table leaves 148..167 unused (Backup Ready(147) is the last item
before Indirect Address 1(168), e-manual and :data:`cadel.hardware.xl430.ITEMS`), so a
real XL430 reads 0 there: a host can tell an emulator from a real servo by it.  Writing
it is refused (Access Error), as any reserved address.

Lock-step mode (``lockstep=True``): the emulated time stands still until the host lets
it pass.  The thread still answers every packet at once, but the clock advances only by
:meth:`Emulator.advance_to` (called by a :class:`LockstepClock` when the host sleeps
until its next period) and by the bus time of each exchange (its wire time with
``wire_timing``; a status packet the host never gets costs it the SDK's packet timeout,
:data:`LOCKSTEP_PACKET_TIMEOUT_S`).  Before the clock advances, every byte the host has
written is received and executed, so a Goal PWM sent without an answer (sync write)
takes effect at the same emulated instant on an idle and on a busy machine: a session in
lock-step is deterministic whatever the load.

Baud rate: a pty carries no baud rate, but the host's setting can be read back with
``tcgetattr``; a servo whose Baud Rate(8) does not match the host's rate does not hear
the host (as on a real bus).  If the host's rate cannot be read, every servo hears it.

Factory-fresh servos (:meth:`Emulator.factory_fresh`, ``cadel emulate --factory N``): N
servos as shipped, every one ID 1 at 57 600 baud with Return Delay Time 250 (500 us) and
the factory EEPROM.  Servos that share an ID all obey an instruction for it and all
answer: their answers collide on the shared line (:func:`~cadel.hardware.packet_rules.
wired_and`), so the host reads a corrupt packet, as on a real half-duplex TTL bus.  The
daisy-chain cable of each servo can be pulled and plugged back (:meth:`Emulator.connect`,
or the lines ``disconnect N`` / ``connect N`` on the standalone emulator's stdin, see
:func:`handle_command`): an unplugged servo has no power, hears nothing and drives 0 V;
plugged back it powers up (RAM at its defaults, EEPROM kept).  EEPROM survives REBOOT
and power cycles; a new ID or baud rate applies right after the status packet of its
WRITE (which carries the old ID).

Fault injection (methods of :class:`Emulator`, callable from any thread): response
faults (:meth:`~Emulator.drop_responses`, :meth:`~Emulator.delay_responses`,
:meth:`~Emulator.corrupt_responses`), bus faults (:meth:`~Emulator.silence`,
:meth:`~Emulator.unplug`), output-stage faults (:meth:`~Emulator.stick_torque`,
:meth:`~Emulator.lose_torque`, :meth:`~Emulator.reverse_leads`) and servo events
(:meth:`~Emulator.raise_hardware_error`, :meth:`~Emulator.set_supply_voltage`,
:meth:`~Emulator.heat`, :meth:`~Emulator.power_cycle`).

Long module: the emulator's runtime -- the thread, the two time bases (real time and
lock-step) and the measure of the first against the wall clock (the real-time factor,
its register and status lines), the packet schedule with wire timing, the pty's
plug/unplug lifecycle and the emulator process -- which share one lock and one clock
(a split candidate: the real-time factor and the standalone process's command line,
:class:`RealTimeMonitor`, :class:`StatusLines`, :func:`serve`, into a module of their
own); the protocol rules
(:mod:`~cadel.hardware.packet_rules`), the faults (:mod:`~cadel.hardware.emulator_faults`)
and the servo firmware (:mod:`~cadel.hardware.emulated_servo`) are modules of their own.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import subprocess
import sys
import tempfile
import termios
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from cadel.errors import BusError, ConfigError
from cadel.hardware import protocol as p
from cadel.hardware import xl430
from cadel.hardware.emulated_servo import CONTROL_PERIOD_S, EmulatedServo, MotorReading
from cadel.hardware.emulator_faults import FaultInjection
from cadel.hardware.faults import FaultState, corrupt
from cadel.hardware.packet_rules import COLLISION_SKEW_BITS, answers_awaited, execute, wired_and
from cadel.hardware.physics import PlantPhysics, ThermalParams
from cadel.hardware.protocol import ErrorCode
from cadel.hardware.pty_transport import PtyTransport
from cadel.kinds import ResponseFault

#: Largest lag of the simulated clock behind the wall clock [s]; beyond it the clock is
#: re-based (simulated time runs slower instead of jumping).
MAX_CATCH_UP_S = 0.25
#: Default time a servo is deaf after REBOOT [s] (not published; a real XL430 needs
#: some hundreds of ms, kept short so tests stay fast).
DEFAULT_REBOOT_TIME_S = 0.1
#: Longest wait of :meth:`Emulator.unplug` for the emulator thread to release the pty [s].
UNPLUG_TIMEOUT_S = 5.0
#: Emulated time a host loses to a status packet that never comes, in lock-step mode [s]:
#: the SDK's packet timeout ``2 * LATENCY_TIMER + 2 ms`` with its default 16 ms latency
#: timer (plus the bytes' wire time, neglected).  A delayed answer at least this late is
#: lost to the host as well.
LOCKSTEP_PACKET_TIMEOUT_S = 0.034
#: Longest wall-clock wait of the host for the emulator thread to receive what it wrote,
#: in lock-step mode [s] (a guard against a dead thread, not a timing requirement).
LOCKSTEP_SYNC_TIMEOUT_S = 10.0
#: ID and baud rate of a servo as shipped (the e-manual's defaults of ID(7), Baud Rate(8)).
FACTORY_ID = 1
FACTORY_BAUD = 57_600
#: The emulator's vendor-free register (see the module docstring): the real-time factor,
#: 2 bytes unsigned, 0.001 per unit, at an address the XL430 control table leaves unused.
A_REAL_TIME_FACTOR = 160
RTF_REGISTER_SIZE = 2
#: Its value before the first measurement, and in lock-step mode.
RTF_UNMEASURED = 0
RTF_LOCKSTEP = 0xFFFF
#: Sliding window of the real-time factor [s] (wall time).
RTF_WINDOW_S = 1.0
#: Below this real-time factor the emulator warns (once per episode) ...
RTF_WARN_BELOW = 0.9
#: ... and an episode ends when it is back at or above this one.
RTF_RECOVERED_AT = 0.95
#: Shortest wall time between two samples of the real-time factor [s].
RTF_SAMPLE_S = 0.01

_TERMIOS_BAUDS = {
    getattr(termios, f"B{b}"): b
    for b in (
        9600,
        19200,
        38400,
        57600,
        115200,
        230400,
        460800,
        500000,
        576000,
        921600,
        1000000,
        1152000,
        2000000,
        2500000,
        3000000,
        3500000,
        4000000,
    )
    if hasattr(termios, f"B{b}")
}


def _stderr_line(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class RealTimeMonitor:
    """Emulated seconds per wall second over a sliding window, and a warning when slow.

    Parameters
    ----------
    window_s : float
        Length of the sliding window [s] of wall time.
    warn_below : float
        A factor below it starts a slow episode: :meth:`sample` calls ``warn`` once
        with a sentence that names the factor and what it means.
    recovered_at : float
        A factor at or above it ends the episode (the next drop warns again).
    warn : callable or None
        Takes the warning's text (default: one line on stderr).

    Examples
    --------
    >>> m = RealTimeMonitor(warn=print)
    >>> for k in range(201):
    ...     _ = m.sample(k * 0.01, k * 0.005)   # emulated time at half speed
    cadel emulator: emulated time runs at 0.50x the wall clock (over the last 0.5 s): every profile, Bus Watchdog, overload and thermal time of the emulated servos runs 2.0 times slower than the host expects; lower the machine's load, or use lock-step mode
    >>> round(m.factor, 3)
    0.5
    """

    def __init__(
        self,
        window_s: float = RTF_WINDOW_S,
        warn_below: float = RTF_WARN_BELOW,
        recovered_at: float = RTF_RECOVERED_AT,
        warn: Callable[[str], None] | None = None,
    ) -> None:
        if not (math.isfinite(window_s) and window_s > 0):
            raise ConfigError(f"window_s must be a finite number > 0, got {window_s!r}")
        self.window_s = float(window_s)
        self.warn_below = float(warn_below)
        self.recovered_at = float(recovered_at)
        self.warn = warn or _stderr_line
        self._samples: collections.deque[tuple[float, float]] = collections.deque()
        #: The last measured factor (None until the window is half full).
        self.factor: float | None = None
        #: The lowest factor measured so far (None: none yet).
        self.lowest: float | None = None
        #: Slow episodes so far (each warned once).
        self.episodes = 0
        self._slow = False

    def sample(self, wall_s: float, emulated_s: float) -> float | None:
        """Record the emulated clock ``emulated_s`` [s] at wall time ``wall_s`` [s]; return
        the factor (None until the window is half full).  Samples closer than
        :data:`RTF_SAMPLE_S` to the previous one are skipped."""
        q = self._samples
        if q and wall_s - q[-1][0] < RTF_SAMPLE_S:
            return self.factor
        q.append((wall_s, emulated_s))
        # keep one sample at or before the window's start
        while len(q) > 2 and q[1][0] <= wall_s - self.window_s:
            q.popleft()
        span = wall_s - q[0][0]
        if span < 0.5 * self.window_s:
            return self.factor
        f = (emulated_s - q[0][1]) / span
        self.factor = f
        self.lowest = f if self.lowest is None else min(self.lowest, f)
        if f < self.warn_below and not self._slow:
            self._slow = True
            self.episodes += 1
            self.warn(
                f"cadel emulator: emulated time runs at {f:.2f}x the wall clock (over the last "
                f"{min(span, self.window_s):.1f} s): every profile, Bus Watchdog, overload and "
                f"thermal time of the emulated servos runs {1.0 / max(f, 1e-9):.1f} times "
                "slower than the host expects; lower the machine's load, or use lock-step mode"
            )
        elif f >= self.recovered_at:
            self._slow = False
        return f


@dataclass(frozen=True)
class EmulatorOptions:
    """Settings of an :class:`Emulator` (all have defaults).

    Parameters
    ----------
    baud : int
        Baud rate the servos start at [bit/s]; must be one of the XL430's rates
        (:data:`cadel.hardware.xl430.BAUD_RATES`).  57600 is the factory default.
    wire_timing : bool
        Add wire time (10 bits per byte) and Return Delay Time to every answer (default;
        False: an ideal bus that answers at once).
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
    lockstep : bool
        Lock-step mode (see the module docstring): emulated time advances only through
        :meth:`Emulator.advance_to` / a :class:`LockstepClock`, never with the wall clock.
    position_p_gain_divisor, position_i_gain_divisor, position_d_gain_divisor, \
velocity_p_gain_divisor, velocity_i_gain_divisor : int
        Divisors of the emulated firmware's own loops (internal gain = table value /
        divisor); default the e-manual's (:data:`cadel.hardware.xl430.GAIN_DIVISORS`:
        128, 65536, 16, 128, 65536).  The host's conversions keep the e-manual's: a
        divisor here makes the emulated servo differ from the one cadel designs for (the
        scenario's ``[emulator]`` table, :func:`truth_options`).
    """

    baud: int = 57_600
    wire_timing: bool = True
    coupled: bool = False
    mount_signs: tuple[int, ...] | None = None
    initial_positions: tuple[int, ...] | None = None
    supply_voltage_v: float | None = None
    reboot_time_s: float = DEFAULT_REBOOT_TIME_S
    thermal: ThermalParams = ThermalParams()  # noqa: RUF009 - frozen: one shared default is safe
    lockstep: bool = False
    position_p_gain_divisor: int = xl430.GAIN_DIVISORS["position_p_gain"]
    position_i_gain_divisor: int = xl430.GAIN_DIVISORS["position_i_gain"]
    position_d_gain_divisor: int = xl430.GAIN_DIVISORS["position_d_gain"]
    velocity_p_gain_divisor: int = xl430.GAIN_DIVISORS["velocity_p_gain"]
    velocity_i_gain_divisor: int = xl430.GAIN_DIVISORS["velocity_i_gain"]

    @property
    def gain_divisors(self) -> dict[str, int]:
        """Every gain item's divisor in the emulated firmware, by item name (the
        feed-forward gains keep the e-manual's /4)."""
        return {
            **xl430.GAIN_DIVISORS,
            **{name: getattr(self, f"{name}_divisor") for name in _TRUTH_DIVISORS},
        }


#: The gain items whose divisor an :class:`EmulatorOptions` (and the scenario's
#: ``[emulator]`` table) can change.
_TRUTH_DIVISORS = (
    "position_p_gain",
    "position_i_gain",
    "position_d_gain",
    "velocity_p_gain",
    "velocity_i_gain",
)
#: Present Position of a servo at power-up when no position is given [tick].
POWER_UP_TICKS = 2048


def truth_options(
    scenario: Any,
    n_servos: int,
    base: EmulatorOptions | None = None,
    *,
    encoder_offsets: bool = True,
) -> EmulatorOptions:
    """``base`` with the emulator-only truths of the scenario's ``[emulator]`` table.

    The gain divisors of the emulated firmware, and each servo's Present Position at
    power-up, ``2048 + emulator.encoder_offset_ticks[k]`` (where the encoder reads with
    the arm at its zero pose; no offsets: ``base``'s positions).  Nothing else of
    ``base`` changes.

    Parameters
    ----------
    scenario : cadel.config.Scenario
    n_servos : int
        Servos of the emulator; offsets, if any, must be one per servo.
    base : EmulatorOptions, optional
        The other settings (default :class:`EmulatorOptions`).
    encoder_offsets : bool
        False: leave the power-up positions as ``base`` has them (servos on a bench
        have no zero pose for an offset to refer to).

    Raises
    ------
    ConfigError
        If the scenario lists offsets for another number of servos.
    """
    base = base or EmulatorOptions()
    table = scenario.emulator
    changes: dict[str, Any] = {
        f"{name}_divisor": int(value) for name, value in table.gain_divisors().items()
    }
    offsets = tuple(int(o) for o in table.encoder_offset_ticks) if encoder_offsets else ()
    if offsets:
        if len(offsets) != n_servos:
            raise ConfigError(
                f"emulator.encoder_offset_ticks lists {len(offsets)} offset(s), one per motor, "
                f"but the emulator has {n_servos} servo(s); give [] or one per servo"
            )
        changes["initial_positions"] = tuple(POWER_UP_TICKS + o for o in offsets)
    return dataclasses.replace(base, **changes)


def truth_lines(scenario: Any, *, encoder_offsets: bool = True) -> list[str]:
    """The scenario's ``[emulator]`` values that differ from the e-manual, one phrase each
    (``"position_p_gain_divisor 256 (e-manual 128)"``); [] for an e-manual servo.
    ``encoder_offsets=False`` leaves the offsets out (see :func:`truth_options`)."""
    table = scenario.emulator
    out = [
        f"{name}_divisor {value} (e-manual {xl430.GAIN_DIVISORS[name]})"
        for name, value in table.gain_divisors().items()
        if value != xl430.GAIN_DIVISORS[name]
    ]
    if encoder_offsets and any(table.encoder_offset_ticks):
        out.append(f"encoder_offset_ticks {list(table.encoder_offset_ticks)}")
    return out


class Emulator(FaultInjection):
    """Any number of XL430-W250-T servos on one pty, run by a background thread.

    Parameters
    ----------
    ids : sequence of int
        IDs of the servos, in the order of the plant's motors.
    model : cadel.model.DeviceModel or None
        Physics parameters; None: ``cadel.model.default_device_model()``.
    options : EmulatorOptions or None
        Everything else (see :class:`EmulatorOptions` for each field and its default).
    baud, wire_timing, coupled, mount_signs, initial_positions, supply_voltage_v, \
reboot_time_s, thermal, lockstep
        Override that field of ``options`` (None: keep it), e.g.
        ``Emulator([1, 2], baud=1_000_000, wire_timing=True, lockstep=True)``.
    duplicate_ids : bool
        Allow servos that share an ID (their answers collide, see the module doc);
        :meth:`factory_fresh` sets it.
    wall_clock : callable or None
        The wall clock of real-time mode [s] (default ``time.monotonic``; a test injects
        a fake one to drive the emulator's real time).
    on_warning : callable or None
        Takes each warning of the emulator (a slow real-time factor, see
        :class:`RealTimeMonitor`); default: one line on stderr.

    Examples
    --------
    >>> with Emulator(ids=[1, 2]) as emu:                    # doctest: +SKIP
    ...     print(emu.port)
    /dev/pts/5
    """

    def __init__(
        self,
        ids: Sequence[int] = (1,),
        model: object | None = None,
        options: EmulatorOptions | None = None,
        *,
        baud: int | None = None,
        wire_timing: bool | None = None,
        coupled: bool | None = None,
        mount_signs: Sequence[int] | None = None,
        initial_positions: Sequence[int] | None = None,
        supply_voltage_v: float | None = None,
        reboot_time_s: float | None = None,
        thermal: ThermalParams | None = None,
        lockstep: bool | None = None,
        duplicate_ids: bool = False,
        wall_clock: Callable[[], float] | None = None,
        on_warning: Callable[[str], None] | None = None,
    ) -> None:
        opts = options or EmulatorOptions()
        given: dict[str, Any] = {
            "baud": baud,
            "wire_timing": wire_timing,
            "coupled": coupled,
            "mount_signs": None if mount_signs is None else tuple(int(m) for m in mount_signs),
            "initial_positions": (
                None if initial_positions is None else tuple(int(x) for x in initial_positions)
            ),
            "supply_voltage_v": supply_voltage_v,
            "reboot_time_s": reboot_time_s,
            "thermal": thermal,
            "lockstep": lockstep,
        }
        opts = dataclasses.replace(opts, **{k: v for k, v in given.items() if v is not None})
        ids = [int(i) for i in ids]
        distinct = duplicate_ids or len(set(ids)) == len(ids)
        if not ids or not distinct or any(not 0 <= i <= 252 for i in ids):
            raise ConfigError(f"emulator ids must be distinct integers 0..252, got {ids}")
        codes = {v: k for k, v in xl430.BAUD_RATES.items()}
        if opts.baud not in codes:
            raise ConfigError(f"emulator baud must be one of {sorted(codes)}, got {opts.baud}")
        if model is None:
            from cadel.model import default_device_model

            model = default_device_model()
        self.model = model
        self.options = opts
        n = len(ids)
        signs = opts.mount_signs
        if signs is None:
            signs = tuple(model.mount_signs) if opts.coupled else (1,) * n  # type: ignore[attr-defined]
        positions = opts.initial_positions or (POWER_UP_TICKS,) * n
        if len(positions) != n:
            raise ConfigError(f"initial_positions must hold {n} values, got {len(positions)}")
        self.physics = PlantPhysics(model, n, coupled=opts.coupled, mount_signs=signs)  # type: ignore[arg-type]
        self.servos = [
            EmulatedServo(
                i,
                initial_position=int(pos),
                baud_code=codes[opts.baud],
                thermal=opts.thermal,
                gain_divisors=opts.gain_divisors,
            )
            for i, pos in zip(ids, positions, strict=True)
        ]
        self.supply_voltage_v = float(
            opts.supply_voltage_v if opts.supply_voltage_v is not None else model.supply_voltage_v  # type: ignore[attr-defined]
        )
        self.faults = FaultState()
        self._wall_now: Callable[[], float] = wall_clock or time.monotonic
        #: The real-time factor (real-time mode; see :attr:`real_time_factor`).
        self.rtf = RealTimeMonitor(warn=on_warning)
        self._rtf_code = -1
        self._lock = threading.RLock()
        self._rx = threading.Condition(self._lock)
        self._sim_t = 0.0
        #: Lock-step mode: the emulated clock [s] (>= the physics time ``_sim_t``, which
        #: moves in control periods); the host's sleeps and the bus time advance it.
        self._clock_t = 0.0
        #: Bytes received from the host(s) and executed (lock-step synchronisation).
        self.bytes_received = 0
        self._t0_wall = self._wall_now()
        self._bus_free_wall = 0.0
        self._outbox: list[tuple[float, bytes]] = []
        self._parser = p.FrameParser(max_gap_s=0.0015 if opts.wire_timing else None)
        self._transport: PtyTransport | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._unplugged = False
        self._released = threading.Event()  # set by the thread once it closed the pty
        #: (until_s, fn): called every control period, see :meth:`each_period`.
        self._disturbances: list[tuple[float, Callable[[Emulator], None]]] = []
        #: fn(time_s, elbow_angle_rad) after every control period: see add_tick_listener.
        self._listeners: list[Callable[[float, float], None]] = []
        self.packets_received = 0
        self.packets_sent = 0
        self.error: BaseException | None = None
        #: Indices (chain order) of the servos whose daisy-chain cable is pulled.
        self._disconnected: set[int] = set()
        self._sense_all(0.0)
        self._show_rtf(RTF_LOCKSTEP if opts.lockstep else RTF_UNMEASURED)

    @classmethod
    def factory_fresh(
        cls, n_servos: int = 2, model: object | None = None, **overrides: Any
    ) -> Emulator:
        """``n_servos`` servos as shipped: all ID 1 at 57 600 baud, factory EEPROM.

        Return Delay Time is the factory 250 (500 us).  The servos clash on ID 1 until
        all but one are disconnected (:meth:`connect`) and re-addressed.  ``overrides``
        are the other keyword arguments of :class:`Emulator` (``coupled``, ``lockstep``
        ...); ``ids`` and ``baud`` are the factory's.

        Examples
        --------
        >>> emu = Emulator.factory_fresh(2)   # doctest: +SKIP
        >>> emu.ids                           # doctest: +SKIP
        [1, 1]
        """
        if not (isinstance(n_servos, int) and n_servos >= 1):
            raise ConfigError(f"factory_fresh needs n_servos >= 1, got {n_servos!r}")
        for key in ("ids", "baud", "duplicate_ids"):
            if key in overrides:
                raise ConfigError(
                    f"factory_fresh sets {key} itself (the factory's); do not pass {key}"
                )
        return cls(
            [FACTORY_ID] * n_servos, model, baud=FACTORY_BAUD, duplicate_ids=True, **overrides
        )

    # ---------------------------------------------------------------- lifecycle
    @property
    def port(self) -> str:
        """Device path for the host (``/dev/pts/N``); valid after :meth:`start`.

        After :meth:`unplug` it is the path the adapter had (which no longer exists).
        """
        if self._transport is None:
            raise ConfigError(
                "emulator port is not open; call start() or use it as a context manager"
            )
        return self._transport.port

    def start(self) -> Emulator:
        """Open the pty and start the background thread; return self."""
        if self._thread is not None:
            return self
        self._transport = PtyTransport()
        self._unplugged = False
        self._released.clear()
        self._t0_wall = 0.0 if self.options.lockstep else self._wall_now() - self._sim_t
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

    def run_forever(self, poll: Callable[[], None] | None = None) -> None:
        """Start (if needed) and block until :meth:`stop` or KeyboardInterrupt.

        ``poll`` is called about five times a second meanwhile (a status line, say).
        """
        self.start()
        try:
            while self._thread is not None and self._thread.is_alive():
                self._thread.join(timeout=0.2)
                if poll is not None:
                    poll()
        finally:
            self.stop()
        if self.error is not None:
            raise self.error

    # ---------------------------------------------------------------- inspection
    @property
    def time_s(self) -> float:
        """Simulated time since start [s] (of the physics: a multiple of 1 ms)."""
        with self._lock:
            return self._sim_t

    @property
    def lockstep(self) -> bool:
        """True in lock-step mode."""
        return self.options.lockstep

    @property
    def clock_s(self) -> float:
        """The emulated clock [s]: in lock-step mode the host's time (physics time plus
        the bus time of the period so far); in real-time mode the physics time."""
        with self._lock:
            return self._clock_t if self.options.lockstep else self._sim_t

    # ------------------------------------------------------------------ lock-step
    def wait_received(self, n_bytes: int, timeout_s: float = LOCKSTEP_SYNC_TIMEOUT_S) -> None:
        """Block until ``n_bytes`` bytes (in total) have been received and executed.

        Raises
        ------
        BusError
            If the thread has not received them within ``timeout_s`` of wall time (it is
            dead or the host wrote to another port), or the emulator failed.
        """
        with self._rx:
            done = self._rx.wait_for(
                lambda: (
                    self.bytes_received >= n_bytes
                    or self._unplugged
                    or self._stop.is_set()
                    or self.error is not None
                ),
                timeout_s,
            )
            if self.error is not None:
                raise BusError(f"the emulator failed: {self.error!r}") from self.error
            if not done:
                raise BusError(
                    f"lock-step emulator received {self.bytes_received} of the {n_bytes} bytes "
                    f"the host wrote within {timeout_s:g} s; is its thread running?"
                )

    def advance_to(self, t_s: float) -> None:
        """Lock-step mode: let the emulated clock reach ``t_s`` [s], running the physics.

        Nothing happens if the clock is already there (time never runs backwards).

        Raises
        ------
        ConfigError
            In real-time mode (the wall clock drives it there) or for a non-finite time.
        """
        if not self.options.lockstep:
            raise ConfigError("advance_to needs an emulator in lock-step mode (lockstep=True)")
        if not math.isfinite(t_s):
            raise ConfigError(f"advance_to needs a finite time, got {t_s!r}")
        with self._lock:
            if t_s > self._clock_t:
                self._clock_t = float(t_s)
            self._ticks_until(self._clock_t)

    def _ticks_until(self, t_s: float) -> None:
        while self._sim_t + CONTROL_PERIOD_S <= t_s + 1e-9:
            self._tick()

    def _wall(self) -> float:
        """Time base of the packet schedule: the wall clock, or in lock-step the emulated clock."""
        return self._clock_t if self.options.lockstep else self._wall_now()

    def servo_at(self, index: int) -> EmulatedServo:
        """The servo at position ``index`` of the chain (0-based, the plant's motor order)."""
        if not (isinstance(index, int) and 0 <= index < len(self.servos)):
            raise ConfigError(
                f"emulator servo index must be 0..{len(self.servos) - 1}, got {index!r}"
            )
        return self.servos[index]

    def connect(self, index: int, connected: bool = True) -> None:
        """Plug (``connected=True``) or pull the daisy-chain cable of servo ``index``.

        The cable carries power and data: a pulled servo is off (torque off, 0 V, deaf
        and mute; its motor is braked by the back-emf like any servo at 0 V).  Plugged
        back, it powers up as after a power cycle: RAM at its defaults, EEPROM (ID,
        baud rate ...) as it was, turn count lost.  Nothing happens if it already is in
        that state.

        Parameters
        ----------
        index : int
            Position in the chain, 0-based (``servos[index]``).
        connected : bool
            True: plug in; False: pull out.
        """
        s = self.servo_at(index)
        with self._lock:
            if connected and index in self._disconnected:
                self._disconnected.discard(index)
                s.power_cycle(self._sim_t, 0.0)
            elif not connected and index not in self._disconnected:
                self._disconnected.add(index)
                s.power_cycle(self._sim_t, 0.0)  # power gone: RAM lost, torque off
                s.pwm_out = 0.0

    def connected(self, index: int) -> bool:
        """True if servo ``index``'s daisy-chain cable is plugged in."""
        self.servo_at(index)
        with self._lock:
            return index not in self._disconnected

    def place_forearm(self, elbow_angle_rad: float, move_s: float = 1.0) -> None:
        """A therapist takes the forearm and holds it at ``elbow_angle_rad`` [rad]: it is
        moved there smoothly over ``move_s`` of emulated time (the servos' encoders follow
        it, as a real one would: a jump of several turns in one period would alias their
        turn count) and held at rest until :meth:`release_forearm`.

        Raises
        ------
        ConfigError
            Uncoupled, or an angle outside the emulated arm's end stops.
        """
        self.physics.check_place(elbow_angle_rad)
        if not (math.isfinite(move_s) and move_s > 0):
            raise ConfigError(f"move_s must be a finite number > 0, got {move_s!r}")
        with self._lock:
            self._release_locked()
            start, t0, target = self.physics.elbow_angle_rad, self._sim_t, float(elbow_angle_rad)

            def hold(emu: Emulator) -> None:
                f = min(1.0, (emu._sim_t - t0) / move_s)
                f = f * f * (3.0 - 2.0 * f)  # smoothstep: at rest at both ends
                emu.physics.place(start + (target - start) * f)

            self._holding: Callable[[Emulator], None] | None = hold
            self._disturbances.append((math.inf, hold))

    def release_forearm(self) -> None:
        """The therapist lets the forearm go (it moves under its weight and the motors)."""
        with self._lock:
            self._release_locked()

    def _release_locked(self) -> None:
        hold = getattr(self, "_holding", None)
        if hold is not None:
            self._disturbances = [(u, fn) for u, fn in self._disturbances if fn is not hold]
            self._holding = None

    def servo(self, dxl_id: int) -> EmulatedServo:
        """The (first, in chain order) servo that has ID ``dxl_id`` now."""
        with self._lock:
            for s in self.servos:
                if s.id == dxl_id:
                    return s
        raise ConfigError(f"emulator has no servo with id {dxl_id}; ids are {self.ids}")

    @property
    def ids(self) -> list[int]:
        """Present IDs, in plant-motor order."""
        return [s.id for s in self.servos]

    def add_tick_listener(self, fn: Callable[[float, float], None]) -> None:
        """Call ``fn(time_s, elbow_angle_rad)`` after every 1 ms control period, in the
        emulator's thread (the emulated patient sensors record the arm's truth this way,
        :class:`cadel.sensors.emulated.ArmTruth`); ``fn`` must be quick and not raise."""
        with self._lock:
            self._listeners.append(fn)

    @property
    def elbow_angle_rad(self) -> float:
        """Elbow angle of a coupled emulator [rad] (NaN uncoupled)."""
        with self._lock:
            return self.physics.elbow_angle_rad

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
        while (
            thread is not None
            and thread is not threading.current_thread()
            and thread.is_alive()
            and not self._released.is_set()
            and time.monotonic() < deadline
        ):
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

    # --------------------------------------------------------------- the thread
    def _release_transport(self) -> None:
        """Close the pty of an unplugged emulator and drop what was in flight."""
        with self._lock:
            if self._transport is not None:
                self._transport.close()
            self._outbox.clear()
            self._released.set()

    def _run(self) -> None:
        if self.options.lockstep:
            self._run_lockstep()
            return
        try:
            while not self._stop.is_set():
                with self._lock:
                    tr = None if self._unplugged else self._transport
                    if self._unplugged and not self._released.is_set():
                        self._release_transport()  # closed by this thread: no fd race
                if tr is None:  # unplugged: the servos run on, nobody talks to them
                    self._advance(self._wall_now(), budget_s=0.002)
                    with self._lock:
                        next_tick_w = self._t0_wall + self._sim_t + CONTROL_PERIOD_S
                    self._stop.wait(max(0.0, min(next_tick_w - self._wall_now(), 0.05)))
                    continue
                if tr.wait_readable(0):
                    self._receive(tr.read())
                self._flush(tr)
                # bounded simulation work, so answers never wait for a long catch-up
                self._advance(self._wall_now(), budget_s=0.002)
                self._flush(tr)
                now_w = self._wall_now()
                with self._lock:
                    next_tick_w = self._t0_wall + self._sim_t + CONTROL_PERIOD_S
                    next_send_w = self._outbox[0][0] if self._outbox else math.inf
                # sleep until the next period or answer is due (or a packet comes): waking
                # early to spin on the last fraction of a period costs the host's CPU more
                # than the scheduler's lateness (tens of microseconds) costs the servos
                timeout = min(next_tick_w, next_send_w, now_w + 0.05) - now_w
                if timeout > 0.0 and tr.wait_readable(timeout):
                    self._receive(tr.read())
        except BaseException as err:  # noqa: BLE001 - surfaced by run_forever / tests
            self.error = err

    def _run_lockstep(self) -> None:
        """The thread in lock-step mode: answer packets at once; time is the host's."""
        try:
            while not self._stop.is_set():
                with self._lock:
                    tr = None if self._unplugged else self._transport
                    if self._unplugged and not self._released.is_set():
                        self._release_transport()
                if tr is None:
                    with self._rx:
                        self._rx.notify_all()
                    self._stop.wait(0.05)
                    continue
                if tr.wait_readable(0.05):
                    self._receive(tr.read())
                    self._flush(tr)
        except BaseException as err:  # noqa: BLE001 - surfaced by run_forever / tests / wait_received
            self.error = err
            with self._rx:
                self._rx.notify_all()

    def _advance(self, now_w: float, budget_s: float = math.inf) -> None:
        """Run control periods until the simulated clock reaches ``now_w`` or the budget ends.

        If the simulation falls more than :data:`MAX_CATCH_UP_S` behind (a starved thread,
        a slow plant), the clock is re-based: simulated time then runs slower than wall
        time instead of jumping.
        """
        clock = self._wall_now
        t_start = clock()
        with self._lock:
            lag = now_w - self._t0_wall - self._sim_t
            if lag > MAX_CATCH_UP_S:
                self._t0_wall += lag - MAX_CATCH_UP_S
            target = now_w - self._t0_wall
            ticked = False
            while self._sim_t + CONTROL_PERIOD_S <= target + 1e-9:
                self._tick()
                ticked = True
                if clock() - t_start > budget_s:
                    break
            if ticked:
                # emulated seconds per wall second, sampled as periods run (the lag behind
                # the wall clock counts: re-based time is time lost to the host)
                f = self.rtf.sample(now_w, self._sim_t)
                if f is not None:
                    self._show_rtf(min(max(round(f * 1000.0), 1), RTF_LOCKSTEP - 1))

    def _show_rtf(self, code: int) -> None:
        """Put the real-time factor register (:data:`A_REAL_TIME_FACTOR`) of every servo
        at ``code`` (0.001 units, or :data:`RTF_UNMEASURED` / :data:`RTF_LOCKSTEP`)."""
        if code == self._rtf_code:
            return
        self._rtf_code = code
        raw = int(code).to_bytes(RTF_REGISTER_SIZE, "little")
        end = A_REAL_TIME_FACTOR + RTF_REGISTER_SIZE
        for s in self.servos:
            s.mem[A_REAL_TIME_FACTOR:end] = raw

    @property
    def real_time_factor(self) -> float | None:
        """Emulated seconds per wall second over the last :data:`RTF_WINDOW_S` [-], in
        real-time mode (None before the first measurement, and in lock-step mode, where
        the host's clock drives the emulated time and the factor means nothing)."""
        if self.options.lockstep:
            return None
        with self._lock:
            return self.rtf.factor

    def real_time_status(self) -> str:
        """One phrase for a status line: ``"real time x0.98"``, ``"real time: not measured
        yet"`` or ``"lock-step"``."""
        if self.options.lockstep:
            return "lock-step"
        f = self.real_time_factor
        return "real time: not measured yet" if f is None else f"real time x{f:.2f}"

    def _tick(self) -> None:
        t = self._sim_t
        if self._disturbances:
            self._disturbances = [(u, fn) for u, fn in self._disturbances if t < u]
            for _, fn in self._disturbances:
                fn(self)
        volts = []
        for k, s in enumerate(self.servos):
            if k in self._disconnected:  # no power: the armature sees 0 V
                volts.append(0.0)
                continue
            s.watchdog(t)
            s.supply_voltage_v = self.supply_voltage_v
            s.stall_torque_nm = self.physics.stall_torque_nm(self.supply_voltage_v)
            s.resistance_ohm = self.physics.model.motor.resistance_ohm
            v = s.control(t)
            volts.append(max(-self.supply_voltage_v, min(self.supply_voltage_v, v)))
        self.physics.step(volts, CONTROL_PERIOD_S)
        self._sim_t = t + CONTROL_PERIOD_S
        self._sense_all(CONTROL_PERIOD_S)
        if self._listeners:
            alpha = self.physics.elbow_angle_rad
            for listen in self._listeners:
                listen(self._sim_t, alpha)

    def _sense_all(self, dt_s: float) -> None:
        v, t = self.supply_voltage_v, self._sim_t
        for s, r in zip(self.servos, self.physics.readings(), strict=True):
            s.sense(MotorReading(*r), v, t, dt_s)

    def _flush(self, tr: PtyTransport) -> None:
        now_w = self._wall()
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
        with self._rx:
            now_w = self._wall()
            frames = self._parser.feed(data, now_w)
            host_baud = self._host_baud() if frames else None
            for frame in frames:
                self.packets_received += 1
                lost = self._dispatch(frame, self._wall(), host_baud)
                if self.options.lockstep:
                    # the host waits for the answers (or its timeout): that time passes
                    end = self._bus_free_wall
                    if lost:
                        end = max(end, now_w + LOCKSTEP_PACKET_TIMEOUT_S)
                    if self._outbox:
                        end = max(end, max(t for t, _ in self._outbox))
                    if end > self._clock_t:
                        self._clock_t = end
                    self._ticks_until(self._clock_t)
            self._outbox.sort(key=lambda item: item[0])
            self.bytes_received += len(data)
            self._rx.notify_all()

    def _host_baud(self) -> int | None:
        tr = self._transport
        try:
            speed = termios.tcgetattr(tr.fileno())[5] if tr else None
        except termios.error:
            return None
        return _TERMIOS_BAUDS.get(speed)

    # ------------------------------------------------------------ protocol rules
    def _dispatch(self, frame: bytes, now_w: float, host_baud: int | None) -> bool:
        """Execute one instruction frame; True if a status packet due to the host was lost."""
        now_s = self._sim_t
        listeners = [
            s
            for k, s in enumerate(self.servos)
            if k not in self._disconnected
            and not s.rebooting(now_s)
            and s.id not in self.faults.silent_ids
            and (host_baud is None or s.baud() == host_baud)
        ]
        baud = host_baud or self.options.baud
        wire = self.options.wire_timing
        start_w = max(now_w, self._bus_free_wall) + (len(frame) * 10.0 / baud if wire else 0.0)
        self._bus_free_wall = start_w
        try:
            pkt = p.decode_instruction(frame)
        except p.PacketError:
            target = frame[4] if len(frame) > 4 else None
            lost = False
            for s in listeners:
                if s.id == target:  # a CRC (or layout) error addressed to this servo
                    lost |= self._schedule(
                        [(s, p.encode_status(p.StatusPacket(s.id, s.error_byte(ErrorCode.CRC))))],
                        start_w,
                        baud,
                    )
            return lost
        bcast = pkt.id == p.BROADCAST_ID
        targets = [s for s in listeners if bcast or s.id == pkt.id]
        for s in targets:
            s.heard(now_s)
        replies = execute(pkt, targets, bcast, now_s, self.options.reboot_time_s) if targets else []
        lost = self._schedule(replies, start_w, baud)
        # fewer answers than the host waits for: it waits out its timeout (lock-step accounts it)
        return lost or len(replies) < answers_awaited(pkt)

    @staticmethod
    def _collide(
        replies: list[tuple[EmulatedServo, bytes]], baud: int
    ) -> list[tuple[EmulatedServo, bytes]]:
        """Merge consecutive answers that carry the same ID (servos sharing an ID answer
        in the same turn) into the wired-AND of their transmitters: the k-th of them
        starts :data:`COLLISION_SKEW_BITS` bits plus its extra Return Delay Time later."""
        out: list[tuple[EmulatedServo, bytes]] = []
        k = 0
        while k < len(replies):
            j = k + 1
            while j < len(replies) and replies[j][1][4:5] == replies[k][1][4:5]:
                j += 1
            group = replies[k:j]
            if len(group) == 1:
                out.append(group[0])
            else:
                rdt0 = min(s.return_delay_s() for s, _ in group)
                delays = [
                    n * COLLISION_SKEW_BITS + (s.return_delay_s() - rdt0) * baud
                    for n, (s, _) in enumerate(group)
                ]
                out.append((group[0][0], wired_and([d for _, d in group], delays)))
            k = j
        return out

    def _schedule(
        self, replies: list[tuple[EmulatedServo, bytes]], start_w: float, baud: int
    ) -> bool:
        """Queue status packets; True if one was lost to the host (dropped, or in lock-step
        delayed beyond the host's packet timeout).  Answers of servos that share an ID
        are sent as the one collided signal the line carries."""
        t = start_w
        wire = self.options.wire_timing
        lost = False
        for s, data in self._collide(replies, baud):
            if wire:
                t += s.return_delay_s() + len(data) * 10.0 / baud
            fault = self.faults.take(s.id)
            send_at = t
            if fault is not None:
                if fault.kind is ResponseFault.DROP:
                    lost = True
                    continue
                if fault.kind is ResponseFault.CORRUPT:
                    data = corrupt(data)
                elif fault.kind is ResponseFault.DELAY:
                    if self.options.lockstep and fault.delay_s >= LOCKSTEP_PACKET_TIMEOUT_S:
                        lost = True  # the host gave up before it came
                        continue
                    send_at += fault.delay_s
            self._outbox.append((send_at, data))
        self._bus_free_wall = max(self._bus_free_wall, t)
        return lost


class LockstepClock:
    """The host's clock for an emulator in lock-step mode (:class:`cadel.clock.Clock`).

    :meth:`now` is the emulated clock; :meth:`sleep_until` first waits until the
    emulator has received and executed every byte the attached host has written, then
    advances the emulated time (running the servos and the plant).  Give it to the
    host's :class:`~cadel.hardware.bus.DynamixelBus` (``clock=``), which attaches its
    byte count when it opens, and to the session.

    Parameters
    ----------
    emulator : Emulator
        An emulator created with ``lockstep=True``.
    pace : float
        0: as fast as it computes.  > 0: also wait on the wall clock so that emulated
        time runs at most ``pace`` times real time (1.0 for a demonstration); a slow
        machine then runs slower, never differently.

    Examples
    --------
    >>> emu = Emulator([1, 2], baud=1_000_000, lockstep=True, coupled=True)  # doctest: +SKIP
    >>> clock = LockstepClock(emu)                                          # doctest: +SKIP
    >>> bus = DynamixelBus(emu.port, 1_000_000, clock=clock)               # doctest: +SKIP
    """

    realtime = False

    def __init__(self, emulator: Emulator, pace: float = 0.0) -> None:
        if not emulator.lockstep:
            raise ConfigError("LockstepClock needs an emulator created with lockstep=True")
        if not (math.isfinite(pace) and pace >= 0):
            raise ConfigError(f"pace must be a finite number >= 0, got {pace!r}")
        self.emulator = emulator
        self._host: Callable[[], int] | None = None
        self._offset = 0
        self.pace = float(pace)

    @property
    def pace(self) -> float:
        """At most this many times real time (0: as fast as the host goes)."""
        return self._pace_factor

    @pace.setter
    def pace(self, value: float) -> None:
        # paced from now on: a pace set after a calibration does not let the session
        # run unpaced until it has caught up with the real time since the clock was made
        if not (math.isfinite(value) and value >= 0):
            raise ConfigError(f"pace must be a finite number >= 0, got {value!r}")
        self._pace_factor = float(value)
        self._wall0 = time.monotonic()
        self._t0 = self.emulator.clock_s

    def attach_host(self, bytes_written: Callable[[], int]) -> None:
        """Follow a host port's count of written bytes (called by the bus when it opens,
        before it writes; bytes from earlier hosts are already executed)."""
        self._host = bytes_written
        self._offset = self.emulator.bytes_received - int(bytes_written())

    def _sync(self) -> None:
        if self._host is not None:
            self.emulator.wait_received(int(self._host()) + self._offset)

    def now(self) -> float:
        self._sync()
        return self.emulator.clock_s

    def sleep_until(self, t_s: float) -> None:
        self._sync()
        self.emulator.advance_to(t_s)
        self._pace(self.emulator.clock_s)

    def _pace(self, clock_s: float) -> None:
        """With ``pace`` > 0, wait on the wall clock until emulated time ``clock_s`` [s] is
        at most ``pace`` times the real time since the pace was set."""
        if self.pace > 0:
            wait = self._wall0 + (clock_s - self._t0) / self.pace - time.monotonic()
            if wait > 0:
                time.sleep(wait)

    def sleep(self, duration_s: float) -> None:
        if duration_s > 0:
            self.sleep_until(self.now() + duration_s)

    def __repr__(self) -> str:
        return f"LockstepClock(now={self.emulator.clock_s!r}, pace={self.pace!r})"


def spawn_emulator_process(
    ids: Sequence[int] = (1, 2),
    *,
    baud: int = 1_000_000,
    wire_timing: bool = True,
    coupled: bool = True,
    factory: int = 0,
    commands: bool = False,
    scenario: str | os.PathLike[str] | None = None,
    overrides: Sequence[str] = (),
) -> tuple[subprocess.Popen[str], str]:
    """Run an emulator in its own process (:func:`serve`); return the process and its port.

    An emulator in another process is what a host program meets on a real bus: it
    keeps running (and its servos' bus watchdogs keep counting) when the host process
    dies, and it does not share the host's interpreter lock.  Stop it with
    ``proc.send_signal(signal.SIGINT)`` or ``proc.terminate()``.

    Parameters
    ----------
    ids, baud
        The servos' IDs and baud rate (ignored with ``factory``).
    wire_timing : bool
        Wire time and Return Delay Time on every answer.
    coupled : bool
        True: the default scenario's forearm (the standalone emulator's default);
        False: ``--bench`` (independent unloaded servos).
    factory : int
        > 0: that many factory-fresh servos (``--factory N``: all ID 1 at 57 600 baud).
    commands : bool
        True: the process reads ``disconnect N`` / ``connect N`` lines on its stdin
        (``proc.stdin``, a pipe; :func:`handle_command`).
    scenario : path, optional
        Carry this scenario file's device (default: the built-in scenario).
    overrides : sequence of str
        ``key=value`` overrides of that scenario (``--set``), e.g.
        ``["emulator.position_p_gain_divisor=256"]``.

    Raises
    ------
    BusError
        If the emulator does not print a pseudo-terminal path.
    """
    cmd = [sys.executable, "-m", "cadel.hardware.emulator"]
    if factory:
        cmd += ["--factory", str(int(factory))]
    else:
        cmd += ["--ids", ",".join(map(str, ids)), "--baud", str(int(baud))]
    cmd.append("--wire-timing" if wire_timing else "--no-wire-timing")
    if not coupled:
        cmd.append("--bench")
    if commands:
        cmd.append("--commands")
    if scenario is not None:
        cmd += ["--scenario", os.fspath(scenario)]
    for item in overrides:
        cmd += ["--set", str(item)]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # stderr goes to a file, not a pipe nobody reads (a full pipe would block it)
    err = tempfile.TemporaryFile(mode="w+")  # noqa: SIM115 - the child's stderr, open while it runs
    proc = subprocess.Popen(
        cmd,
        stdin=subprocess.PIPE if commands else subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=err,
        text=True,
        env=env,
    )
    port = proc.stdout.readline().strip() if proc.stdout is not None else ""
    if not port.startswith("/dev/"):
        proc.kill()
        proc.wait()
        err.seek(0)
        raise BusError(f"the emulator process printed no port (got {port!r}): {err.read().strip()}")
    return proc, port


#: Help of the commands :func:`handle_command` understands (one per line).
COMMANDS_HELP = (
    "disconnect N   pull servo N's daisy-chain cable (N = 1 is the first servo on the chain)",
    "connect N      plug it back in (it powers up: RAM defaults, EEPROM kept)",
    "list           show every servo: chain position, ID, baud rate, cable",
    "pose DEG       take the forearm to DEG (elbow angle from the horizontal) and hold it",
    "release        let the forearm go",
)


def handle_command(emulator: Emulator, line: str) -> str:
    """Apply one control line of the standalone emulator; return the reply (one line).

    ``disconnect N`` / ``connect N`` pull or plug the daisy-chain cable of the N-th
    servo on the chain (1-based, :meth:`Emulator.connect`); ``list`` describes the
    servos.  A blank line returns ""; anything else returns the help.

    Examples
    --------
    >>> handle_command(emu, "disconnect 2")   # doctest: +SKIP
    'servo 2 (ID 1) disconnected'
    """
    words = line.strip().lower().split()
    if not words:
        return ""
    if words[0] == "list" and len(words) == 1:
        rows = []
        for k, s in enumerate(emulator.servos):
            cable = "connected" if emulator.connected(k) else "DISCONNECTED"
            rows.append(f"servo {k + 1}: ID {s.id}, {s.baud()} baud, {cable}")
        return "; ".join(rows)
    if words[0] in ("connect", "disconnect") and len(words) == 2:
        try:
            n = int(words[1])
            s = emulator.servo_at(n - 1)
        except (ValueError, ConfigError):
            return f"no servo {words[1]!r}: the chain has servos 1..{len(emulator.servos)}"
        emulator.connect(n - 1, words[0] == "connect")
        return f"servo {n} (ID {s.id}) {words[0]}ed"
    if words[0] == "pose" and len(words) == 2:
        try:
            deg = float(words[1])
        except ValueError:
            return f"pose needs an elbow angle in degrees, got {words[1]!r}"
        emulator.place_forearm(math.radians(deg))
        return f"forearm moved to {deg:g} deg and held there ('release' lets it go)"
    if words[0] == "release" and len(words) == 1:
        emulator.release_forearm()
        return "forearm released"
    return "commands: " + "; ".join(" ".join(h.split()) for h in COMMANDS_HELP)


def _read_commands(
    emulator: Emulator, stream: Any, reply: Callable[[str], None]
) -> None:  # pragma: no cover - exercised through the emulator process
    for line in stream:
        try:
            out = handle_command(emulator, line)
        except Exception as err:  # noqa: BLE001 - a bad line must not kill the emulator
            out = f"command failed: {err}"
        if out:
            reply(out)


class StatusLines:
    """The standalone emulator's status lines: the real-time factor whenever it changes
    notably (checked every :attr:`every_s` of wall time), and a last line at exit.

    Parameters
    ----------
    emulator : Emulator
    show : callable
        Takes each line (``cadel emulate`` writes them to stderr).
    prefix : str
        Start of every line.
    every_s : float
        Wall time between two checks [s].
    notable : float
        A change of the factor at least this large since the last line shown is shown.
    clock : callable
        Wall clock [s] (``time.monotonic``; a test injects another).
    """

    def __init__(
        self,
        emulator: Emulator,
        show: Callable[[str], None],
        prefix: str = "cadel emulator",
        every_s: float = 3.0,
        notable: float = 0.05,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.emulator = emulator
        self.show = show
        self.prefix = prefix
        self.every_s = float(every_s)
        self.notable = float(notable)
        self.clock = clock
        self._next = clock() + self.every_s
        self._shown: float | None = None
        self._wall0: float | None = None
        self._emu0 = 0.0

    def poll(self) -> None:
        """Show a line if it is time and the factor moved notably since the last one."""
        now = self.clock()
        if self._wall0 is None:
            self._wall0, self._emu0 = now, self.emulator.time_s
        if now < self._next or self.emulator.lockstep:
            return
        self._next = now + self.every_s
        f = self.emulator.real_time_factor
        if f is None or (self._shown is not None and abs(f - self._shown) < self.notable):
            return
        self._shown = f
        self.show(
            f"{self.prefix}: {self.emulator.real_time_status()} "
            f"(emulated time {self.emulator.time_s:.1f} s)"
        )

    def final(self) -> str:
        """The line at exit: emulated and wall time, their ratio and the slowest second."""
        emu = self.emulator
        if emu.lockstep:
            return f"{self.prefix}: stopped after {emu.time_s:.1f} s of emulated time (lock-step)"
        wall = self.clock() - self._wall0 if self._wall0 is not None else 0.0
        done = emu.time_s - self._emu0
        ratio = f"x{done / wall:.2f} on average" if wall > 0.5 else "too short to measure"
        low = emu.rtf.lowest
        lowest = "" if low is None else f", slowest second x{low:.2f}"
        slow = emu.rtf.episodes
        warned = f", {slow} slow episode(s) below x{RTF_WARN_BELOW:g}" if slow else ""
        return (
            f"{self.prefix}: stopped after {emu.time_s:.1f} s of emulated time; real time "
            f"{ratio}{lowest}{warned}"
        )


def serve(
    emulator: Emulator,
    announce: Callable[[str], None] = print,
    commands: Any = None,
    reply: Callable[[str], None] | None = None,
    status: StatusLines | None = None,
) -> None:
    """Start ``emulator``, announce its port and run it until SIGINT or SIGTERM.

    Both signals are handled explicitly: a process started from a shell's background job
    inherits SIGINT as *ignored*, and an emulator that ignores Ctrl-C is left running.
    The previous handlers are restored afterwards (main thread only; elsewhere the
    signals keep their handlers).

    ``commands``: a text stream (e.g. ``sys.stdin``) whose lines are applied with
    :func:`handle_command` by a daemon thread; each reply goes to ``reply`` (default:
    stderr).  ``status``: the real-time factor's status lines (:class:`StatusLines`),
    polled while it runs and closed with its last line.
    """
    import signal

    def stop(signum: int, frame: object) -> None:
        raise KeyboardInterrupt

    old: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, stop)
    try:
        emulator.start()
        announce(emulator.port)
        if commands is not None:
            out = reply or (lambda text: print(text, file=sys.stderr, flush=True))
            threading.Thread(
                target=_read_commands,
                args=(emulator, commands, out),
                name="cadel-emulator-commands",
                daemon=True,
            ).start()
        emulator.run_forever(status.poll if status is not None else None)
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
        for sig, h in old.items():
            signal.signal(sig, h)
        if status is not None:
            status.show(status.final())


def stdin_commands_usable() -> bool:
    """True if this process may read control lines from stdin.

    A pipe or file is fine; a terminal only while the process is in the terminal's
    foreground (a background job that reads its terminal is stopped by SIGTTIN).
    """
    try:
        fd = sys.stdin.fileno()
    except (AttributeError, OSError, ValueError):
        return False
    if not os.isatty(fd):
        return True
    try:
        return os.tcgetpgrp(fd) == os.getpgrp()
    except OSError:
        return False


def build_emulator(
    ids: Sequence[int],
    baud: int,
    *,
    wire_timing: bool = True,
    bench: bool = False,
    factory: int = 0,
    scenario: Any = None,
) -> tuple[Emulator, str]:
    """The standalone emulator (``cadel emulate``, ``python -m cadel.hardware.emulator``).

    It carries the forearm of ``scenario`` (a :class:`cadel.config.Scenario`, default the
    built-in scenario), coupled through the cables, unless ``bench`` is set or the servo
    count differs from the device's motors (then independent unloaded servos); its
    servos have the scenario's ``[emulator]`` truths (:func:`truth_options`: gain
    divisors, and with the forearm the encoder offsets).  Returns the emulator and one
    line that says which load it carries, with the scenario's ``--set`` overrides
    (``scenario.overrides``) and its truths that differ from the e-manual.
    """
    from cadel.config import load_scenario
    from cadel.model import DeviceModel

    sc = scenario if scenario is not None else load_scenario(None)
    model = DeviceModel.from_scenario(sc)
    n = int(factory) if factory else len(ids)
    coupled = not bench and n == model.n_motors
    overrides = list(getattr(sc, "overrides", ()) or ())
    given = f" with --set {', '.join(overrides)}" if overrides else ""
    if coupled:
        pat = sc.patient
        lo, hi = pat.range_of_motion_deg
        load = (
            f"carrying the forearm of {getattr(sc, 'source', None) or 'the scenario'}{given}: "
            f"{pat.forearm_mass_kg:g} kg, {pat.forearm_length_m:g} m, range of motion "
            f"{lo:g}..{hi:g} deg, mounting {list(sc.device.motor_mounting)} (--bench: no load)"
        )
    elif bench:
        load = "on the bench: independent servos with no load (no forearm)"
    else:
        load = (
            f"on the bench: {n} servo(s) cannot carry the scenario's {model.n_motors}-motor "
            "forearm, so they run independent with no load"
        )
    if not coupled and given:
        load += f" (scenario {getattr(sc, 'source', None) or ''}{given})"
    # the encoder offsets say where the encoders read at the forearm's zero pose: bench
    # servos have no zero pose (they start at 2048, as without the table)
    truth = truth_options(sc, n, encoder_offsets=coupled)
    truths = truth_lines(sc, encoder_offsets=coupled)
    if truths:
        load += "; its servos differ from the e-manual: " + ", ".join(truths)
    if not coupled and any(sc.emulator.encoder_offset_ticks):
        load += "; emulator.encoder_offset_ticks not applied (no forearm, no zero pose)"
    opts: dict[str, Any] = {"wire_timing": wire_timing, "coupled": coupled, "options": truth}
    if factory:
        emu = Emulator.factory_fresh(int(factory), model, **opts)
    else:
        emu = Emulator(list(ids), model, baud=baud, **opts)
    return emu, load


def _main(argv: Sequence[str] | None = None) -> int:
    """``python -m cadel.hardware.emulator``: the process :func:`spawn_emulator_process` runs."""
    import argparse

    ap = argparse.ArgumentParser(
        prog="python -m cadel.hardware.emulator",
        description="XL430-W250-T servos on a pty (see cadel emulate)",
    )
    ap.add_argument("--ids", default="1,2")
    ap.add_argument("--baud", type=int, default=1_000_000)
    ap.add_argument(
        "--wire-timing",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="wire time and Return Delay Time on every answer (default on)",
    )
    ap.add_argument("--bench", action="store_true", help="no forearm: independent servos")
    ap.add_argument("--coupled", action="store_true", help="deprecated: coupled is the default")
    ap.add_argument("--scenario", default=None, help="carry this scenario file's device")
    ap.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a value of the scenario it carries (repeatable)",
    )
    ap.add_argument("--factory", type=int, default=0, help="N factory-fresh servos (ID 1, 57600)")
    ap.add_argument("--commands", action="store_true", help="read connect/disconnect on stdin")
    a = ap.parse_args(argv)
    ids = [int(t) for t in a.ids.split(",") if t.strip()]
    sc = None
    try:
        if a.scenario or a.overrides:
            from pathlib import Path

            from cadel.config import load_scenario

            sc = load_scenario(Path(a.scenario) if a.scenario else None, a.overrides)
        emu, load = build_emulator(
            ids, a.baud, wire_timing=a.wire_timing, bench=a.bench, factory=a.factory, scenario=sc
        )
    except ConfigError as err:  # one line (the host quotes it), not a traceback
        print(f"cadel emulator: error: {err}", file=sys.stderr, flush=True)
        return 2
    print(f"cadel emulator: {load}", file=sys.stderr, flush=True)
    serve(
        emu,
        announce=lambda port: print(port, flush=True),
        commands=sys.stdin if a.commands and stdin_commands_usable() else None,
        status=StatusLines(emu, _stderr_line),
    )
    return 0


if __name__ == "__main__":
    sys.exit(_main())
