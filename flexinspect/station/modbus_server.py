"""The simulated Modbus station: a pymodbus TCP server with a simulated z stage.

The client backend is :mod:`flexinspect.station.modbus`; this module is the *device*
side, the only other module that imports pymodbus. It implements a station's register
map (:mod:`flexinspect.station.config`) over a register image of its own
(:class:`DeviceState`), so the same code answers whatever map the station file gives:

* the light registers hold what was written (the client's camera reads them back);
* writing the command starts a move to the z target (``move``), homes (``home``) or
  stops (``stop``); the device acts on every write of the command register;
* :class:`StageModel` moves at a finite speed, sets ``moving`` while it does and
  ``in position`` when it stopped at the target, optionally with backlash (the z actual
  is the load side, which lags the motor by up to half the backlash after a reversal)
  and with injected faults (:class:`Faults`): a move that stalls, the fault bit on a
  given move, registers that answer exception code 2 (illegal data address), a restart
  at a given request (registers and stage back to their power-on state, connections
  dropped or kept);
* it answers as a strict PLC does (:class:`DeviceState`): exception code 2 for an
  address no signal uses (or a request straddling one), 3 for a value out of its
  register's range (a light beyond 0-100 %, a z target beyond the travel, an unknown
  command; nothing is written), 11 for another unit id (:class:`_OneDevice`); a move
  beyond the travel that still reaches the stage raises the fault bit (a soft limit).

Addresses here are the 0-based addresses on the wire. The legacy pymodbus datastore
(``ModbusDeviceContext`` with ``ModbusSequentialDataBlock(address, ...)``) puts a
block's first value at wire address ``address - 1``; this module uses pymodbus's
``SimData``/``SimDevice`` (which replace that datastore in pymodbus 3.11+ and 4), whose
addresses are the wire addresses, and a test checks the result against pyModbusTCP.

:func:`running_server` starts a server on a free loopback port in a background thread
(for tests); :func:`serve` runs one in the foreground until SIGINT or SIGTERM (for
``flexinspect station serve``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pymodbus.constants import ExcCodes
from pymodbus.server import ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice
from pymodbus.simulator.simcore import SimCore

from flexinspect.errors import HardwareError, InputError
from flexinspect.lightstate import LightState
from flexinspect.station.config import (
    BIT_TABLES,
    ModbusConfig,
    RegisterMap,
    Signal,
    StationConfig,
)
from flexinspect.station.modbus import decode, encode

log = logging.getLogger(__name__)
logging.getLogger("pymodbus").addHandler(logging.NullHandler())

TABLES = ("coil", "discrete_input", "holding_register", "input_register")
_FUNCTION_TABLE = {
    1: "coil",
    5: "coil",
    15: "coil",
    2: "discrete_input",
    3: "holding_register",
    6: "holding_register",
    16: "holding_register",
    22: "holding_register",
    23: "holding_register",
    4: "input_register",
}
ILLEGAL_ADDRESS = 2
ILLEGAL_VALUE = 3


@dataclass
class Faults:
    """Faults to inject into the simulated stage (all off by default).

    ``stall_after_moves``: that many moves arrive; the next one stops half way with the
    moving bit set, forever. ``fault_on_move``: the fault bit rises during that move
    (1-based). ``exception_registers``: register addresses (any register table) whose
    requests answer exception code 2 (illegal data address). ``restart_at_request``: the
    device restarts (:meth:`DeviceState.restart`: registers and stage back to their
    power-on state) when it receives that request (1-based), and, with
    ``restart_drops_connections`` (the default), drops every connection without
    answering it, as a power cycle does; otherwise it answers on the same connection,
    from its power-on state.
    """

    stall_after_moves: int | None = None
    fault_on_move: int | None = None
    exception_registers: frozenset[int] = field(default_factory=frozenset)
    restart_at_request: int | None = None
    restart_drops_connections: bool = True


@dataclass(frozen=True)
class StageStatus:
    z_mm: float
    moving: bool
    homed: bool
    fault: bool
    in_position: bool


class StageModel:
    """A z stage with finite speed, status bits, backlash and injected faults.

    Its state is computed from the clock when asked (no timer thread). Thread safe.
    """

    def __init__(
        self,
        travel_mm: tuple[float, float],
        start_z_mm: float = 0.0,
        *,
        speed_mm_s: float = 50.0,
        backlash_mm: float = 0.0,
        homed: bool = True,
        home_z_mm: float | None = None,
        faults: Faults | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        lo, hi = float(travel_mm[0]), float(travel_mm[1])
        if not lo < hi:
            raise ValueError(f"travel_mm must be (lowest, highest), got {travel_mm}")
        if not lo <= start_z_mm <= hi:
            raise ValueError(f"start z {start_z_mm:g} mm is outside the travel {lo:g} .. {hi:g}")
        if speed_mm_s <= 0:
            raise ValueError("speed_mm_s must be > 0")
        self.travel_mm = (lo, hi)
        self.start_z_mm = float(start_z_mm)
        self.speed_mm_s = float(speed_mm_s)
        self.backlash_mm = float(backlash_mm)
        self.home_z_mm = min(max(0.0 if home_z_mm is None else home_z_mm, lo), hi)
        self.faults = faults or Faults()
        self.clock = clock
        self._lock = threading.RLock()
        self._motor = float(start_z_mm)
        self._load = float(start_z_mm)
        self._homed = homed
        self._fault = False
        self._in_position = True
        self._move: tuple[float, float, float, float, float | None] | None = None
        # (t0, motor from, motor to, load at t0, stall z or None)
        self._homing = False
        self.moves = 0
        self.commands: list[tuple[str, float]] = []

    # -- commands ------------------------------------------------------------------------

    def move(self, target_mm: float) -> None:
        with self._lock:
            self._settle()
            self.commands.append(("move", target_mm))
            lo, hi = self.travel_mm
            if not math.isfinite(target_mm) or not lo - 1e-9 <= target_mm <= hi + 1e-9:
                log.warning("move to %g mm is beyond the travel: fault", target_mm)
                self._stop_at_now()
                self._fault = True
                return
            if self._fault:
                return  # a latched fault: only homing clears it
            self.moves += 1
            stall = None
            if (
                self.faults.stall_after_moves is not None
                and self.moves > self.faults.stall_after_moves
            ):
                stall = self._motor + (target_mm - self._motor) / 2
            if self.faults.fault_on_move is not None and self.moves == self.faults.fault_on_move:
                self._fault = True
                self._in_position = False
                return
            self._start(target_mm, stall)
            self._homing = False

    def home(self) -> None:
        with self._lock:
            self._settle()
            self.commands.append(("home", self.home_z_mm))
            self._fault = False
            self._homed = False
            self._homing = True
            self._start(self.home_z_mm, None)

    def stop(self) -> None:
        with self._lock:
            self._settle()
            self.commands.append(("stop", self._motor))
            if self._move is not None:
                self._stop_at_now()
                self._in_position = False

    def power_on(self) -> None:
        """Back to the power-on state: at the start z, still, not homed, no fault."""
        with self._lock:
            self.commands.append(("power on", self.start_z_mm))
            self._motor = self._load = self.start_z_mm
            self._move = None
            self._homing = False
            self._homed = False
            self._fault = False
            self._in_position = True

    def raise_fault(self) -> None:
        """Set the fault bit now (and stop), as a drive error would."""
        with self._lock:
            self._settle()
            self._stop_at_now()
            self._fault = True
            self._in_position = False

    # -- state ---------------------------------------------------------------------------

    def status(self) -> StageStatus:
        with self._lock:
            self._settle()
            moving = self._move is not None
            return StageStatus(
                z_mm=self._load_now(),
                moving=moving,
                homed=self._homed,
                fault=self._fault,
                in_position=self._in_position and not moving,
            )

    def _start(self, target: float, stall: float | None) -> None:
        self._move = (self.clock(), self._motor, float(target), self._load, stall)
        self._in_position = False

    def _motor_now(self) -> tuple[float, bool]:
        """(motor z now, arrived) of the move in progress."""
        assert self._move is not None
        t0, z0, z1, _, stall = self._move
        dist = abs(z1 - z0)
        travelled = self.speed_mm_s * max(self.clock() - t0, 0.0)
        sign = 1.0 if z1 >= z0 else -1.0
        if stall is not None:
            return z0 + sign * min(travelled, abs(stall - z0)), False
        if travelled >= dist:
            return z1, True
        return z0 + sign * travelled, False

    def _load_now(self) -> float:
        if self._move is None:
            return self._load
        motor, _ = self._motor_now()
        return self._load_for(motor)

    def _load_for(self, motor: float) -> float:
        assert self._move is not None
        _, z0, z1, load0, _ = self._move
        half = self.backlash_mm / 2
        if z1 >= z0:
            return max(load0, motor - half)
        return min(load0, motor + half)

    def _settle(self) -> None:
        """Finish a move whose time is up."""
        if self._move is None:
            return
        motor, arrived = self._motor_now()
        if arrived:
            self._load = self._load_for(motor)
            self._motor = motor
            self._move = None
            self._in_position = True
            if self._homing:
                self._homed = True
                self._homing = False

    def _stop_at_now(self) -> None:
        if self._move is not None:
            motor, _ = self._motor_now()
            self._load = self._load_for(motor)
            self._motor = motor
            self._move = None
        self._homing = False


class DeviceState:
    """The register image of a station's map, wired to a :class:`StageModel`.

    It answers as a strict PLC does: an address that no signal of the map uses, read or
    written, answers exception code 2 (illegal data address), and so does a request that
    straddles one, a write to a value the device only reports (z actual, status), or a
    request touching an ``exception_registers`` address; a write whose value is out of
    its signal's range (a light beyond 0-100 %, a z target beyond the travel, a command
    that is not move, home or stop) answers exception code 3 (illegal data value). A
    refused request writes nothing.

    ``read``/``write`` return an exception code (int) or the values / None; every
    server implementation calls them, pymodbus through :func:`sim_device`.
    """

    def __init__(
        self, regmap: RegisterMap, stage: StageModel, *, n_layers: int | None = None
    ) -> None:
        self.map = regmap
        self.stage = stage
        self.n_layers = n_layers or len(regmap.leds)
        self._lock = threading.RLock()
        sizes = dict.fromkeys(TABLES, 1)
        #: ``{table: {address: signal name}}`` of every mapped address.
        self.mapped: dict[str, dict[int, str]] = {t: {} for t in TABLES}
        for name, sig in regmap.signals():
            sizes[sig.table] = max(sizes[sig.table], sig.last + 1)
            for addr in range(sig.address, sig.last + 1):
                self.mapped[sig.table].setdefault(addr, name)
        # What a client may write: the lights, the z target and the command.
        self._writable: list[tuple[str, Signal]] = [
            *regmap.light_signals(),
            ("z target", regmap.z_target),
            ("command", regmap.command),
        ]
        self.writable: dict[str, set[int]] = {t: set() for t in TABLES}
        for _, sig in self._writable:
            self.writable[sig.table].update(range(sig.address, sig.last + 1))
        # Room beyond the last signal: pymodbus's own check answers exception code 2
        # there; inside it, ours (``mapped``) does.
        self.sizes = {t: n + 16 for t, n in sizes.items()}
        self.image: dict[str, list[int]] = {t: [0] * n for t, n in self.sizes.items()}
        self.requests = 0
        self.refused = 0
        self.light_changes = 0
        self.restarts = 0
        #: Closes every client connection (set by the server that serves this state).
        self.drop_connections: Callable[[], None] | None = None
        self._refresh()

    @property
    def faults(self) -> Faults:
        return self.stage.faults

    def _check(self, table: str, address: int, count: int, *, write: bool = False) -> int | None:
        span = range(address, address + count)
        allowed = self.writable[table] if write else self.mapped[table]
        if address < 0 or any(a not in allowed for a in span):
            return ILLEGAL_ADDRESS
        if table not in BIT_TABLES and any(a in self.faults.exception_registers for a in span):
            return ILLEGAL_ADDRESS
        return None

    def _out_of_range(self, table: str, new: list[int], span: range) -> str | None:
        """Why the image ``new`` (of ``table``) holds a value out of range, or None."""
        lo, hi = self.stage.travel_mm
        for name, sig in self._writable:
            if sig.table != table or not (sig.address <= span[-1] and span[0] <= sig.last):
                continue
            if sig.table in BIT_TABLES:
                continue  # a coil is on or off: always in range
            value = decode(sig, new[sig.address : sig.last + 1])
            if not math.isfinite(value):
                return f"{name}: {value} is not a number"
            if name == "command":
                codes = self.map.commands
                if int(value) not in (codes.move, codes.home, codes.stop):
                    return f"command: {value:g} is not move, home or stop"
            elif name == "z target":
                eps = 0.5 / sig.scale
                if not lo - eps <= value <= hi + eps:
                    return f"z target: {value:g} mm is beyond the travel {lo:g} .. {hi:g} mm"
            elif not -0.5 / sig.scale <= value <= 100 + 0.5 / sig.scale:
                return f"{name}: {value:g} % is beyond 0 .. 100 %"
        return None

    def read(self, table: str, address: int, count: int) -> list[int] | int:
        with self._lock:
            self.requests += 1
            code = self._check(table, address, count)
            if code is not None:
                self.refused += 1
                return code
            self._refresh()
            return list(self.image[table][address : address + count])

    def write(self, table: str, address: int, values: Sequence[int]) -> int | None:
        with self._lock:
            self.requests += 1
            if table not in ("coil", "holding_register"):
                return 1  # illegal function
            code = self._check(table, address, len(values), write=True)
            if code is not None:
                self.refused += 1
                return code
            words = [int(v) & 0xFFFF for v in values]
            span = range(address, address + len(words))
            new = list(self.image[table])
            new[address : address + len(words)] = words
            why = self._out_of_range(table, new, span)
            if why is not None:
                log.info("write to %s %d refused (exception code 3): %s", table, address, why)
                self.refused += 1
                return ILLEGAL_VALUE
            self.image[table][address : address + len(words)] = words
            if any(
                sig.table == table and sig.address in span for _, sig in self.map.light_signals()
            ):
                self.light_changes += 1
            cmd = self.map.command
            if cmd.table == table and cmd.address in span:
                self._command(int(decode(cmd, self.image[table][cmd.address : cmd.last + 1])))
            self._refresh()
            return None

    def restart(self) -> None:
        """Power-cycle the device: every register and the stage back to their power-on
        state (lights off, z target 0, the stage at its start z, not homed)."""
        with self._lock:
            self.restarts += 1
            for table in self.image.values():
                table[:] = [0] * len(table)
            self.stage.power_on()
            self._refresh()
            log.warning("the device restarted (registers and stage at their power-on state)")

    def _command(self, code: int) -> None:
        codes = self.map.commands
        if code == codes.move:
            sig = self.map.z_target
            target = decode(sig, self.image[sig.table][sig.address : sig.last + 1])
            self.stage.move(target)
        elif code == codes.home:
            self.stage.home()
        elif code == codes.stop:
            self.stage.stop()
        else:
            log.warning("unknown command %d ignored", code)

    def _refresh(self) -> None:
        """Write the stage's z actual and status into the image."""
        st = self.stage.status()
        sig = self.map.z_actual
        words = encode(sig, st.z_mm)
        self.image[sig.table][sig.address : sig.last + 1] = [int(w) for w in words]
        for name, value in (
            ("moving", st.moving),
            ("homed", st.homed),
            ("fault", st.fault),
            ("in_position", st.in_position),
        ):
            bit_sig = getattr(self.map, name)
            table = self.image[bit_sig.table]
            if bit_sig.bit is None:
                table[bit_sig.address] = int(value)
            else:
                mask = 1 << bit_sig.bit
                word = table[bit_sig.address]
                table[bit_sig.address] = (word | mask) if value else (word & ~mask & 0xFFFF)

    def lights(self) -> LightState:
        """The light state the registers hold now."""
        with self._lock:
            got = {}
            for name, sig in self.map.light_signals():
                got[name] = decode(sig, self.image[sig.table][sig.address : sig.last + 1])
            n = self.n_layers
            return LightState(
                backlight=min(got["backlight"], 100.0),
                leds=tuple(min(got[f"led {k}"], 100.0) for k in range(1, n + 1)),
                diffusers=tuple(min(got[f"diffuser {k}"], 100.0) for k in range(1, n + 1)),
                projector=min(got["projector"], 100.0),
            )


# -- pymodbus ----------------------------------------------------------------------------


def sim_device(state: DeviceState, device_id: int) -> SimDevice:
    """A pymodbus ``SimDevice`` whose every request goes through ``state``."""
    sizes = state.sizes
    bit_count = {t: -(-sizes[t] // 16) * 16 for t in BIT_TABLES}
    for t in BIT_TABLES:
        state.image[t].extend([0] * (bit_count[t] - len(state.image[t])))

    async def action(
        function_code: int,
        start_address: int,
        address: int,
        count: int,
        registers: list[int],
        set_values: list[int] | list[bool] | None,
    ) -> ExcCodes | None:
        faults = state.faults
        if faults.restart_at_request is not None and state.requests + 1 == (
            faults.restart_at_request
        ):
            state.restart()
            if faults.restart_drops_connections and state.drop_connections is not None:
                state.requests += 1
                state.drop_connections()  # the request is never answered
                return ExcCodes.DEVICE_FAILURE
        table = _FUNCTION_TABLE.get(function_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        bits = table in BIT_TABLES
        if set_values is not None:
            values = [int(bool(v)) for v in set_values] if bits else [int(v) for v in set_values]
            code = state.write(table, address, values)
            return ExcCodes(code) if code else None
        # A read: check and refresh through ``state``, then fill pymodbus's registers
        # from our image. For coils and discrete inputs ``address`` is a bit address,
        # ``count`` is in registers of 16 bits and ``registers`` is bit-packed.
        got = state.read(table, address, 1 if bits else count)
        if isinstance(got, int):
            return ExcCodes(got)
        image = state.image[table]
        n = len(registers) - 1  # pymodbus keeps one invalid register at the end
        if bits:
            for i in range(n):
                chunk = image[(start_address + i) * 16 : (start_address + i + 1) * 16]
                registers[i] = sum(1 << b for b, v in enumerate(chunk) if v)
        else:
            registers[:n] = image[start_address : start_address + n]
        return None

    return SimDevice(
        id=device_id,
        simdata=(
            [SimData(0, count=bit_count["coil"], values=False, datatype=DataType.BITS)],
            [SimData(0, count=bit_count["discrete_input"], values=False, datatype=DataType.BITS)],
            [SimData(0, count=sizes["holding_register"], values=0, datatype=DataType.REGISTERS)],
            [SimData(0, count=sizes["input_register"], values=0, datatype=DataType.REGISTERS)],
        ),
        action=action,
    )


# -- stage limits from the station file --------------------------------------------------


def stage_limits(
    config: StationConfig, config_dir: str | Path = ".", scene: str | Path | None = None
) -> tuple[tuple[float, float], float]:
    """``(travel_mm, start_z_mm)`` of the simulated stage.

    The travel is the station's ``modbus.travel_mm``, else the scene's (``scene``, or the
    station's simulated camera), else the replay stack's recorded z range; the start is
    the scene's or stack's start z (0 clipped into the travel otherwise).
    """
    config_dir = Path(config_dir)
    travel = config.modbus.travel_mm
    start: float | None = None
    scene_path = Path(scene) if scene is not None else None
    if scene_path is None and config.camera.simulated is not None:
        scene_path = config_dir / config.camera.simulated
    if scene_path is not None:
        from flexinspect.sim.scene import load_scene

        model, _ = load_scene(scene_path)
        travel = travel or model.stage.travel_mm
        start = model.stage.start_z_mm
    elif config.camera.replay is not None and travel is None:
        from flexinspect.stack import open_stack

        stack = open_stack(config_dir / config.camera.replay)
        travel = travel or stack.z_range
        start = stack.start_z_mm
    if travel is None:
        raise InputError(
            "the simulated stage needs a travel: give modbus.travel_mm in the station file "
            "or a --scene"
        )
    lo, hi = float(travel[0]), float(travel[1])
    start = min(max(0.0 if start is None else start, lo), hi)
    return (lo, hi), start


# -- running a server --------------------------------------------------------------------


@dataclass
class RunningServer:
    """A server started by :func:`running_server` (or :func:`serve`)."""

    host: str
    port: int
    state: DeviceState
    loop: asyncio.AbstractEventLoop
    stop_event: asyncio.Event
    thread: threading.Thread | None = None

    @property
    def stage(self) -> StageModel:
        return self.state.stage

    @property
    def faults(self) -> Faults:
        return self.state.stage.faults

    def restart(self, *, drop_connections: bool = True) -> None:
        """Power-cycle the device now (:meth:`DeviceState.restart`); by default also drop
        every connection, as a power cycle does."""
        self.state.restart()
        if drop_connections and self.state.drop_connections is not None:
            done = threading.Event()

            def drop() -> None:
                assert self.state.drop_connections is not None
                self.state.drop_connections()
                done.set()

            self.loop.call_soon_threadsafe(drop)
            done.wait(5.0)

    def stop(self, timeout: float = 10.0) -> None:
        """Stop listening and drop every connection (idempotent)."""
        if self.loop.is_closed():
            return
        with contextlib.suppress(RuntimeError):  # loop closed meanwhile
            self.loop.call_soon_threadsafe(self.stop_event.set)
        if self.thread is not None and self.thread is not threading.current_thread():
            self.thread.join(timeout)


class _OneDevice(SimCore):
    """pymodbus's simulator core for one device id: a request for another id answers
    exception code 11 (gateway target did not respond), as a gateway does, instead of
    pymodbus's device failure (code 4) for the missing device."""

    def __init__(self, device: SimDevice) -> None:
        super().__init__(device)
        self.only_id = device.id

    async def async_getValues(
        self, device_id: int, func_code: int, address: int, count: int = 1
    ) -> list[int] | list[bool] | ExcCodes:
        if device_id != self.only_id:
            return ExcCodes.GATEWAY_NO_RESPONSE
        return await super().async_getValues(device_id, func_code, address, count)

    async def async_setValues(
        self, device_id: int, func_code: int, address: int, values: list[int] | list[bool]
    ) -> ExcCodes | None:
        if device_id != self.only_id:
            return ExcCodes.GATEWAY_NO_RESPONSE
        return await super().async_setValues(device_id, func_code, address, values)


class _TcpServer(ModbusTcpServer):
    """pymodbus's TCP server for one device (:class:`_OneDevice`) that also remembers its
    connections' transports, so that a shutdown closes every one of them (a connection
    that pymodbus already let go of could otherwise stay open until the garbage
    collector finds it)."""

    def __init__(self, device: SimDevice, **kwargs: Any) -> None:
        super().__init__(device, **kwargs)
        self.context = _OneDevice(device)

    def handle_new_connection(self) -> Any:
        protocol = super().handle_new_connection()
        made = protocol.connection_made
        transports = self.__dict__.setdefault("_flexinspect_transports", [])

        def connection_made(transport: asyncio.BaseTransport) -> None:
            transports.append(transport)
            made(transport)

        protocol.connection_made = connection_made  # type: ignore[method-assign]
        return protocol

    def open_transports(self) -> list[asyncio.BaseTransport]:
        return [t for t in self.__dict__.get("_flexinspect_transports", []) if not t.is_closing()]


async def _serve(
    state: DeviceState,
    device_id: int,
    host: str,
    port: int,
    *,
    started: Callable[[RunningServer], None] | None = None,
    handle_signals: bool = False,
) -> None:
    loop = asyncio.get_running_loop()
    stop_event = asyncio.Event()
    server = _TcpServer(sim_device(state, device_id), address=(host, port))

    def drop_connections() -> None:
        for transport in server.open_transports():
            if isinstance(transport, asyncio.WriteTransport):
                transport.abort()  # at once, unsent answers dropped: a power cut
            else:
                transport.close()

    state.drop_connections = drop_connections
    try:
        await server.serve_forever(background=True)
    except RuntimeError:
        raise HardwareError(
            f"cannot listen on {host}:{port} (is the port in use, or the address not local?)"
        ) from None
    try:
        sockets = getattr(server.transport, "sockets", None) or []
        real_port = sockets[0].getsockname()[1] if sockets else port
        if handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.add_signal_handler(sig, stop_event.set)
        if started is not None:
            started(RunningServer(host, real_port, state, loop, stop_event))
        await stop_event.wait()
    finally:
        if handle_signals:
            for sig in (signal.SIGINT, signal.SIGTERM):
                loop.remove_signal_handler(sig)
        # Let a connection the kernel already accepted reach the loop before closing.
        await asyncio.sleep(0.01)
        await server.shutdown()
        # A connection being accepted while the listener closed is added after pymodbus
        # closed the others; close those too, and let every transport run its close
        # callbacks before the loop ends (else the sockets are left to the collector).
        for _ in range(3):
            await asyncio.sleep(0.005)
            for transport in server.open_transports():
                transport.close()


def make_state(
    config: StationConfig,
    config_dir: str | Path = ".",
    scene: str | Path | None = None,
    *,
    speed_mm_s: float = 50.0,
    backlash_mm: float = 0.0,
    faults: Faults | None = None,
    homed: bool = True,
) -> DeviceState:
    """The register image and stage model of a station file's simulated device."""
    travel, start = stage_limits(config, config_dir, scene)
    stage = StageModel(
        travel, start, speed_mm_s=speed_mm_s, backlash_mm=backlash_mm, faults=faults, homed=homed
    )
    return DeviceState(config.modbus.map, stage, n_layers=config.modbus.n_layers)


@contextlib.contextmanager
def running_server(
    config: StationConfig | ModbusConfig,
    scene: str | Path | None = None,
    *,
    host: str = "127.0.0.1",
    port: int = 0,
    config_dir: str | Path = ".",
    state: DeviceState | None = None,
    **stage_options: Any,
) -> Iterator[RunningServer]:
    """Serve a station's map in a background thread; yields the server (with its port).

    ``port=0`` picks a free port. ``stage_options`` go to :func:`make_state`
    (``speed_mm_s``, ``backlash_mm``, ``faults``, ``homed``). A bare
    :class:`ModbusConfig` needs ``modbus.travel_mm`` or ``state``.
    """
    if state is None:
        if isinstance(config, ModbusConfig):
            if config.travel_mm is None:
                raise InputError("running_server: a ModbusConfig needs travel_mm")
            travel = config.travel_mm
            stage_kw = {k: v for k, v in stage_options.items() if k != "start_z_mm"}
            start = stage_options.get("start_z_mm", min(max(0.0, travel[0]), travel[1]))
            state = DeviceState(
                config.map, StageModel(travel, start, **stage_kw), n_layers=config.n_layers
            )
        else:
            state = make_state(config, config_dir, scene, **stage_options)
    modbus = config if isinstance(config, ModbusConfig) else config.modbus
    ready = threading.Event()
    box: dict[str, Any] = {}

    def started(server: RunningServer) -> None:
        box["server"] = server
        ready.set()

    def run() -> None:
        try:
            asyncio.run(_serve(state, modbus.device_id, host, port, started=started))
        except BaseException as exc:  # reported to the starting thread
            box["error"] = exc
            ready.set()

    thread = threading.Thread(target=run, name=f"modbus-server-{port}", daemon=True)
    thread.start()
    if not ready.wait(10.0):
        raise HardwareError(f"the simulated Modbus server on {host}:{port} did not start")
    if "error" in box:
        raise box["error"]
    server: RunningServer = box["server"]
    server.thread = thread
    try:
        yield server
    finally:
        server.stop()


def serve(
    state: DeviceState,
    *,
    device_id: int = 1,
    host: str = "127.0.0.1",
    port: int = 502,
    started: Callable[[RunningServer], None] | None = None,
) -> None:
    """Serve in the foreground until SIGINT or SIGTERM (then stop cleanly)."""
    asyncio.run(_serve(state, device_id, host, port, started=started, handle_signals=True))
