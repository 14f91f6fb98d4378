"""The Modbus TCP backend: lights and z stage on a PLC or controller (pymodbus client).

This is the only module of the client side that imports pymodbus (the simulated device,
:mod:`flexinspect.station.modbus_server`, is the server side). pymodbus changed keywords
between minor releases, so every call passes ``count=`` and ``device_id=`` by keyword,
and values are converted with ``convert_to_registers`` / ``convert_from_registers``
rather than packed by hand.

Every request goes through :meth:`ModbusLink.request`, which counts round trips, logs
the request and the response at DEBUG, and turns every failure into one
:class:`~flexinspect.errors.HardwareError` sentence naming the endpoint, the table, the
address, the signal and what happened::

    modbus 127.0.0.1:1502: holding register 10 (z target): exception code 2 (illegal data address)

Requests that are safe to repeat (reads; writes of absolute values: the light levels,
the z target, the stop command) are retried after a reconnect, at most
``modbus.retries`` times. A move or home command is never repeated: if its answer is
lost the device may already be moving, so the move fails instead.

A light state change is one ``write_registers`` call per contiguous run of light
registers (one for the default map). A move writes the target, then the command, polls
the status (with the z actual when it is contiguous: one request per poll) until the
stage is in position and not moving, raising on the fault bit and after
``move_timeout_s``, and returns the z read back from the device.

One run per station: :meth:`ModbusLink.connect` locks the station
(:mod:`flexinspect.station.lock`) before anything is sent; ``close()`` lets it go.

A device that restarts comes back with its power-on state. After every reconnect,
before the pending request is sent, the z target, the status and the z actual are read
back (a lost target, a cleared homed bit or a stage at rest that moved is a
:class:`~flexinspect.errors.HardwareError`: a move is never resent), then the lights
(restored when they were lost: they are absolute values). A restart that keeps the
connection is caught by the read-back of the lights and z before every grab and by the
homed bit of every status read.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from pymodbus.client import ModbusTcpClient
from pymodbus.exceptions import ConnectionException, ModbusException, ModbusIOException

from flexinspect.errors import HardwareError, InputError, TravelError
from flexinspect.lightstate import LightState
from flexinspect.station.base import Station
from flexinspect.station.config import (
    BIT_TABLES,
    RANGE,
    TABLE_WORDS,
    ModbusConfig,
    RegisterMap,
    Signal,
    StationConfig,
)
from flexinspect.station.lock import StationLock

log = logging.getLogger(__name__)
# pymodbus logs connection failures at ERROR on its own logger; a library must not print
# them when the application has not configured logging (we raise one sentence instead).
logging.getLogger("pymodbus").addHandler(logging.NullHandler())

_DATATYPE = {
    "uint16": ModbusTcpClient.DATATYPE.UINT16,
    "int16": ModbusTcpClient.DATATYPE.INT16,
    "uint32": ModbusTcpClient.DATATYPE.UINT32,
    "int32": ModbusTcpClient.DATATYPE.INT32,
    "float32": ModbusTcpClient.DATATYPE.FLOAT32,
}

EXCEPTION_NAMES = {
    1: "illegal function",
    2: "illegal data address",
    3: "illegal data value",
    4: "device failure",
    5: "acknowledge",
    6: "device busy",
    7: "negative acknowledge",
    8: "memory parity error",
    10: "gateway path unavailable",
    11: "gateway target did not respond",
}

_READ = {
    "coil": "read_coils",
    "discrete_input": "read_discrete_inputs",
    "holding_register": "read_holding_registers",
    "input_register": "read_input_registers",
}
_WRITE = {"coil": "write_coils", "holding_register": "write_registers"}


# -- values <-> registers ----------------------------------------------------------------


def encode(signal: Signal, value: float) -> list[int] | list[bool]:
    """The registers (or the bit) that carry ``value`` (in units: percent or mm).

    Raises ValueError when the value does not fit the signal's data type.
    """
    if signal.table in BIT_TABLES:
        return [bool(value > 0)]
    counts = value * signal.scale
    if signal.data_type == "float32":
        raw: int | float = float(counts)
    else:
        raw = round(counts)
        lo, hi = RANGE[signal.data_type]
        if not lo <= raw <= hi:
            raise ValueError(
                f"{value:g} is {raw} counts, beyond the {signal.data_type} range {lo} .. {hi}"
            )
    return ModbusTcpClient.convert_to_registers(
        raw, data_type=_DATATYPE[signal.data_type], word_order=signal.word_order
    )


def decode(signal: Signal, words: Sequence[int] | Sequence[bool]) -> float:
    """The value (in units) of ``signal`` from its registers or bit."""
    if signal.table in BIT_TABLES:
        return 1.0 if words[0] else 0.0
    if signal.bit is not None:
        return float((int(words[0]) >> signal.bit) & 1)
    raw = ModbusTcpClient.convert_from_registers(
        [int(w) for w in words],
        data_type=_DATATYPE[signal.data_type],
        word_order=signal.word_order,
    )
    return float(cast(float, raw)) / signal.scale


# -- blocks: contiguous signals, one request ---------------------------------------------


@dataclass
class Block:
    """Signals of one table at contiguous addresses: one request."""

    table: str
    address: int
    count: int
    members: list[tuple[str, Signal]] = field(default_factory=list)

    def where(self) -> str:
        words = TABLE_WORDS[self.table]
        if self.count > 1:
            place = f"{words}s {self.address}-{self.address + self.count - 1}"
        else:
            place = f"{words} {self.address}"
            bits = [s.bit for _, s in self.members if s.bit is not None]
            if len(self.members) == 1 and bits:
                place += f" bit {bits[0]}"
        names = ", ".join(name for name, _ in self.members)
        return f"{place} ({names})"


def plan_blocks(signals: Sequence[tuple[str, Signal]], *, max_count: int = 120) -> list[Block]:
    """Group signals into as few requests as possible: same table, contiguous addresses.

    Status bits that share a register share its read.
    """
    blocks: list[Block] = []
    for name, sig in sorted(signals, key=lambda ns: (ns[1].table, ns[1].address)):
        last = blocks[-1] if blocks else None
        if (
            last is not None
            and last.table == sig.table
            and sig.address <= last.address + last.count
            and sig.last - last.address + 1 <= max_count
        ):
            last.count = max(last.count, sig.last - last.address + 1)
            last.members.append((name, sig))
        else:
            blocks.append(Block(sig.table, sig.address, sig.width, [(name, sig)]))
    return blocks


# -- the link ----------------------------------------------------------------------------


class ModbusExceptionError(HardwareError):
    """The device answered with a Modbus exception response (``code``)."""

    def __init__(self, message: str, code: int) -> None:
        super().__init__(message)
        self.code = code


#: What an error while opening the station probably means, by exception code.
_OPENING_HINTS = {
    1: "does the device implement these function codes?",
    2: "does the station's register map match the device?",
    3: "does the station's register map match the device?",
    10: "is modbus.device_id {device_id} the device's unit id?",
    11: "is modbus.device_id {device_id} the device's unit id?",
}


class ModbusLink:
    """One Modbus TCP connection; every request goes through :meth:`request`.

    ``round_trips`` counts requests sent (retries included); ``retried`` counts the
    repeats; ``reconnects`` the connections opened after the first.
    """

    def __init__(self, config: ModbusConfig, *, lock: bool = True) -> None:
        self.config = config
        self.endpoint = f"modbus {config.host}:{config.port}"
        self._lock_station = lock
        self.lock: StationLock | None = None
        # pymodbus's own retries would resend any request, a move command too: we retry
        # ourselves, only what is safe to repeat.
        self.client = ModbusTcpClient(
            config.host, port=config.port, timeout=config.timeout_s, retries=0
        )
        self.round_trips = 0
        self.retried = 0
        self.reconnects = 0
        self._connected_once = False
        self._reconnected = False  # a reconnect whose device state is not checked yet
        self._checking = False
        #: Called after every reconnect, before the pending request is sent: checks that
        #: the device still holds what was commanded (set by :func:`modbus_station`:
        #: :meth:`ModbusStage.verify`, then :meth:`ModbusLights.restore`).
        self.on_reconnect: Callable[[], None] | None = None
        self._dirty = False  # a request was interrupted: the stream may hold a stale answer

    # -- connection ----------------------------------------------------------------------

    def connect(self) -> None:
        """Lock the station (one run per station, :mod:`flexinspect.station.lock`), then
        connect, retrying ``retries`` times; HardwareError when the station is in use or
        the device is not there."""
        if self._lock_station and self.lock is None:
            cfg = self.config
            self.lock = StationLock.acquire(cfg.host, cfg.port, cfg.device_id)
        attempts = self.config.retries + 1
        try:
            for attempt in range(attempts):
                if attempt:
                    time.sleep(self.config.retry_delay_s)
                if self._open():
                    return
        except BaseException:  # Ctrl-C while connecting: let the station go
            self.release()
            raise
        self.release()
        raise HardwareError(
            f"{self.endpoint}: cannot connect ({self._why_not()}) after {attempts} "
            f"attempt{'s' if attempts > 1 else ''}"
        )

    def _open(self) -> bool:
        self.client.close()
        ok = bool(self.client.connect())
        if ok:
            if self._connected_once:
                self.reconnects += 1
                self._reconnected = True
                log.info("%s: reconnected", self.endpoint)
            self._connected_once = True
            self._dirty = False
        return ok

    def _why_not(self) -> str:
        import socket

        try:
            with socket.create_connection(
                (self.config.host, self.config.port), timeout=self.config.timeout_s
            ):
                return "the connection opened but the client could not use it"
        except TimeoutError:
            return f"no answer within {self.config.timeout_s:g} s"
        except OSError as exc:
            return (exc.strerror or str(exc)).lower()

    def close(self) -> None:
        """Close the connection and release the station's lock."""
        try:
            self.client.close()
        finally:
            self.release()

    def release(self) -> None:
        """Release the station's lock (idempotent)."""
        if self.lock is not None:
            self.lock.release()
            self.lock = None

    @property
    def connected(self) -> bool:
        return bool(self.client.connected)

    # -- requests ------------------------------------------------------------------------

    def request(
        self,
        what: str,
        table: str,
        address: int,
        *,
        count: int | None = None,
        values: Sequence[int] | Sequence[bool] | None = None,
        retry: bool = True,
        retries: int | None = None,
    ) -> Any:
        """Send one read (``count``) or write (``values``) request and return the answer.

        ``what`` names the place and the signals for messages (``holding register 10
        (z target)``). ``retry`` says whether the request is safe to repeat after a lost
        answer or a dropped connection; when it is, the link reconnects and repeats it
        at most ``retries`` (default ``modbus.retries``) times.

        Raises
        ------
        HardwareError
            For an exception response, a time-out or a lost connection.
        """
        write = values is not None
        method = _WRITE.get(table) if write else _READ[table]
        if method is None:
            raise HardwareError(f"{self.endpoint}: {what}: a {TABLE_WORDS[table]} is read-only")
        n_retries = (self.config.retries if retries is None else retries) if retry else 0
        problem = first = ""
        for attempt in range(n_retries + 1):
            if attempt:
                self.retried += 1
                time.sleep(self.config.retry_delay_s)
                log.info(
                    "%s: %s: %s; retry %d of %d", self.endpoint, what, problem, attempt, n_retries
                )
            # Connecting sends nothing, so it is safe even before a command.
            if (self._dirty or not self.client.connected) and not self._open():
                problem = f"cannot reconnect: {self._why_not()}"
                first = first or problem
                continue
            if self._reconnected and self.on_reconnect is not None and not self._checking:
                # The device may have restarted: check what it holds before going on.
                self._reconnected = False
                self._checking = True
                try:
                    self.on_reconnect()
                finally:
                    self._checking = False
            self._dirty = True
            self.round_trips += 1
            log.debug(
                "%s -> %s(%d, %s)",
                self.endpoint,
                method,
                address,
                list(values or []) if write else f"count={count}",
            )
            try:
                if write:
                    answer = getattr(self.client, method)(
                        address, list(values or []), device_id=self.config.device_id
                    )
                else:
                    answer = getattr(self.client, method)(
                        address, count=count or 1, device_id=self.config.device_id
                    )
            except ModbusIOException as exc:
                self.client.close()
                problem = _io_problem(exc, self.config.timeout_s)
                first = first or problem
                continue
            except ConnectionException as exc:
                self.client.close()
                problem = _connection_problem(exc)
                first = first or problem
                continue
            except ModbusException as exc:
                self.client.close()
                problem = f"Modbus error ({exc})"
                first = first or problem
                continue
            except OSError as exc:
                self.client.close()
                problem = f"connection lost ({(exc.strerror or str(exc)).lower()})"
                first = first or problem
                continue
            self._dirty = False
            log.debug("%s <- %s", self.endpoint, answer)
            if answer.isError():
                code = int(getattr(answer, "exception_code", 0))
                name = EXCEPTION_NAMES.get(code, "unknown exception")
                raise ModbusExceptionError(
                    f"{self.endpoint}: {what}: exception code {code} ({name})", code
                )
            if not write:
                got = len(answer.bits if table in BIT_TABLES else answer.registers)
                if got < (count or 1):
                    raise HardwareError(
                        f"{self.endpoint}: {what}: answered {got} values, expected {count}"
                    )
            return answer
        if not retry:
            note = " (a command is never resent)"
        elif n_retries:
            note = f" (after {n_retries + 1} attempts)"
        else:
            note = ""
        told = first if problem == first else f"{first}; then {problem}"
        raise HardwareError(f"{self.endpoint}: {what}: {told}{note}")

    def diagnose(self) -> HardwareError | None:
        """After a lost answer to a command (which is never resent): reconnect once and
        run the reconnect check; the error it raised (the device restarted), or None
        (it sends reads, and the lights again when the device lost them)."""
        if self.on_reconnect is None or self._checking:
            return None
        try:
            if not self._open():
                return None
            self._reconnected = False
            self._checking = True
            try:
                self.on_reconnect()
            finally:
                self._checking = False
        except HardwareError as exc:
            return exc
        return None

    def read(
        self, signals: Sequence[tuple[str, Signal]], *, retries: int | None = None
    ) -> dict[str, float]:
        """Read signals in as few requests as possible; ``{name: value in units}``."""
        out: dict[str, float] = {}
        for block in plan_blocks(signals):
            answer = self.request(
                block.where(), block.table, block.address, count=block.count, retries=retries
            )
            words = answer.bits if block.table in BIT_TABLES else answer.registers
            for name, sig in block.members:
                lo = sig.address - block.address
                out[name] = decode(sig, words[lo : lo + sig.width])
        return out

    def write(
        self,
        items: Sequence[tuple[str, Signal, float]],
        *,
        retry: bool = True,
        retries: int | None = None,
    ) -> None:
        """Write values (in units) in as few requests as possible (contiguous runs)."""
        signals = [(name, sig) for name, sig, _ in items]
        values = {name: value for name, _, value in items}
        for block in plan_blocks(signals):
            words: list[Any] = []
            expect = block.address
            for name, sig in block.members:
                if sig.address != expect:
                    raise ValueError(f"{block.where()}: signals overlap; cannot write them")
                try:
                    words.extend(encode(sig, values[name]))
                except ValueError as exc:
                    raise HardwareError(
                        f"{self.endpoint}: {sig.where()} ({name}): cannot send {exc}"
                    ) from None
                expect = sig.last + 1
            self.request(
                block.where(),
                block.table,
                block.address,
                values=words,
                retry=retry,
                retries=retries,
            )


def _io_problem(exc: ModbusIOException, timeout_s: float) -> str:
    text = str(exc)
    if "No response" in text or "timeout" in text.lower():
        return f"no answer within {timeout_s:g} s"
    return f"bad answer ({text.strip()})"


def _connection_problem(exc: ConnectionException) -> str:
    text = str(exc)
    if "unexpectedly closed" in text:
        return "connection lost (the device closed it)"
    if "Failed to connect" in text or "cannot connect" in text:
        return "connection lost (cannot reconnect)"
    return "connection lost"


# -- lights ------------------------------------------------------------------------------


class ModbusLights:
    """The light sources as holding registers (or coils) of the device."""

    def __init__(
        self, link: ModbusLink, regmap: RegisterMap, n_layers: int, *, settle_s: float = 0.0
    ) -> None:
        self.link = link
        self.map = regmap
        self._n_layers = n_layers
        self.settle_s = settle_s
        self._state = LightState()
        self._commanded: dict[str, float] | None = None  # levels last written
        self._pending = False  # a write of the lights is under way
        self.changes = 0
        self.restored = 0
        self._signals = [
            ("backlight", regmap.backlight),
            *[(f"led {k}", regmap.leds[k - 1]) for k in range(1, n_layers + 1)],
            *[(f"diffuser {k}", regmap.diffusers[k - 1]) for k in range(1, n_layers + 1)],
            ("projector", regmap.projector),
        ]

    @property
    def n_layers(self) -> int:
        return self._n_layers

    @property
    def state(self) -> LightState:
        """The light state last applied (see :meth:`read_state` for the device's)."""
        return self._state

    def _levels(self, state: LightState) -> dict[str, float]:
        levels = {"backlight": state.backlight, "projector": state.projector}
        for k in range(1, self._n_layers + 1):
            levels[f"led {k}"] = state.led(k)
            # The diffuser of an unlit layer does not count; leave it clear.
            levels[f"diffuser {k}"] = state.diffuser(k) if state.led(k) > 0 else 0.0
        return levels

    def apply(self, state: LightState) -> None:
        """Write every source (one request per contiguous run), then settle."""
        if not isinstance(state, LightState):
            raise TypeError(f"expected a LightState (got {type(state).__name__})")
        if state.n_layers_used > self._n_layers:
            raise InputError(
                f"light state {state.describe()} lights layer {state.n_layers_used}, but the "
                f"station has {self._n_layers} LED layers"
            )
        levels = self._levels(state)
        self._pending = True
        try:
            self.link.write([(name, sig, levels[name]) for name, sig in self._signals])
        finally:
            self._pending = False
        self._commanded = levels
        self._state = state
        self.changes += 1
        if self.settle_s > 0:
            time.sleep(self.settle_s)

    def _expected(self) -> dict[str, float]:
        """What each light register should read back: the commanded level through the
        register's encoding (a coil reads 100 % for any level > 0)."""
        assert self._commanded is not None
        return {
            name: decode(sig, encode(sig, self._commanded[name])) for name, sig in self._signals
        }

    def _differences(self, got: dict[str, float]) -> list[str]:
        """``holding register 1 (led 1) reads 0 % (commanded 100 %)`` per light that
        does not hold what was commanded; empty before anything was commanded."""
        if self._commanded is None:
            return []
        out = []
        for (name, sig), (_, want) in zip(self._signals, self._expected().items(), strict=True):
            if abs(got[name] - want) > 1e-9:
                out.append(f"{sig.where()} ({name}) reads {got[name]:g} % (commanded {want:g} %)")
        return out

    def read_state(self) -> LightState:
        """The light state the device holds now (its registers read back).

        Raises :class:`HardwareError` when it is not what was last commanded (the device
        restarted without dropping the connection, or another client wrote the
        registers): a frame is never taken under lights nobody commanded.
        """
        got = self.link.read(self._signals)
        if not self._pending:
            diffs = self._differences(got)
            if diffs:
                raise HardwareError(
                    f"{self.link.endpoint}: {'; '.join(diffs)}: the device restarted or "
                    "another client wrote the lights"
                )
        n = self._n_layers
        return LightState(
            backlight=_percent(got["backlight"]),
            leds=tuple(_percent(got[f"led {k}"]) for k in range(1, n + 1)),
            diffusers=tuple(_percent(got[f"diffuser {k}"]) for k in range(1, n + 1)),
            projector=_percent(got["projector"]),
        )

    def restore(self) -> bool:
        """After a reconnect: read the lights back and, when the device lost them (a
        restart), write the commanded levels again (safe: they are absolute values).
        Returns whether it restored them. Sends only reads while a light change is
        under way (that change writes every light anyway)."""
        if self._commanded is None or self._pending:
            return False
        diffs = self._differences(self.link.read(self._signals, retries=0))
        if not diffs:
            return False
        log.warning(
            "%s: after a reconnect %s; restoring the commanded lights",
            self.link.endpoint,
            "; ".join(diffs),
        )
        self.link.write(
            [(name, sig, self._commanded[name]) for name, sig in self._signals], retries=0
        )
        self.restored += 1
        if self.settle_s > 0:
            time.sleep(self.settle_s)
        return True

    def off(self, *, retries: int | None = None) -> None:
        """Switch every source off (after a reconnect, without checking the device
        first: the lights go off whatever state it is in)."""
        self._pending = True
        check, self.link.on_reconnect = self.link.on_reconnect, None
        try:
            self.link.write([(name, sig, 0.0) for name, sig in self._signals], retries=retries)
        finally:
            self._pending = False
            self.link.on_reconnect = check
        self._commanded = self._levels(LightState())
        self._state = LightState()

    def close(self) -> None:
        """Switch the lights off (best effort) and close the connection."""
        try:
            self.off(retries=min(1, self.link.config.retries))
        except Exception as exc:  # best effort: the run's own error is what matters
            log.warning("%s: could not switch the lights off: %s", self.link.endpoint, exc)
        finally:
            self.link.close()


def _percent(value: float) -> float:
    # Registers are counts; keep the state on a 1e-6 % grid so that equal counts give
    # equal states, and inside 0..100 as LightState requires.
    return min(max(round(value, 6), 0.0), 100.0)


# -- stage -------------------------------------------------------------------------------

_EPS_MM = 1e-9


class ModbusStage:
    """The z stage: target and command in holding registers, actual z and status read back."""

    def __init__(
        self,
        link: ModbusLink,
        regmap: RegisterMap,
        travel_mm: tuple[float, float],
        *,
        settle_s: float = 0.0,
        poll_interval_s: float = 0.01,
        move_timeout_s: float = 10.0,
    ) -> None:
        lo, hi = float(travel_mm[0]), float(travel_mm[1])
        if not lo < hi:
            raise InputError(f"travel_mm must be (lowest, highest), got {travel_mm}")
        self.link = link
        self.map = regmap
        self._travel = (lo, hi)
        self.settle_s = settle_s
        self.poll_interval_s = poll_interval_s
        self.move_timeout_s = move_timeout_s
        self._status = [
            (n, getattr(regmap, n)) for n in ("moving", "homed", "fault", "in_position")
        ]
        self._actual = [("z actual", regmap.z_actual)]
        # Poll the z actual with the status when one request can read both.
        blocks = plan_blocks(self._status + self._actual)
        self._poll = self._status + (self._actual if len(blocks) == 1 else [])
        self._last: tuple[float, float] | None = None  # (target, actual) of the last move
        self._target: float | None = None  # the z target register as last written
        self._homed_seen = False  # the homed bit was set: it must stay set
        self.moves = 0
        self.polls = 0

    @property
    def travel_mm(self) -> tuple[float, float]:
        return self._travel

    @property
    def z_mm(self) -> float:
        """Where the stage is: the z actual read from the device."""
        return self.read_z()

    def read_z(self) -> float:
        """The z actual read from the device (with the status when one request reads
        both). Raises :class:`HardwareError` when the device lost its state since the
        last move: the homed bit cleared, or the stage is not where it stopped."""
        if len(self._poll) > len(self._status):
            status = self.read_status()
            z = status["z actual"]
        else:
            z = self.link.read(self._actual)["z actual"]
        self._check_still(z)
        return z

    def read_status(self) -> dict[str, float]:
        """``moving``, ``homed``, ``fault``, ``in_position`` (0/1), and ``z actual``
        when it is read with them. Raises :class:`HardwareError` when the homed bit,
        once seen set, is clear (the device restarted)."""
        status = self.link.read(self._poll)
        self._check_homed(status)
        return status

    def _check_homed(self, status: dict[str, float], when: str = "") -> None:
        if status["homed"] > 0:
            self._homed_seen = True
        elif self._homed_seen:
            self._homed_seen = False  # said once
            raise HardwareError(
                f"{self.link.endpoint}: {self.map.homed.where()} (homed): the homed bit "
                f"cleared{when}: the device restarted or lost its position; a move is "
                "never resent automatically"
            )

    def _tolerance_mm(self) -> float:
        # A stage at rest may dither or settle inside its in-position window: allow two
        # counts of the z actual and at least 20 um (a tenth of a typical fine step).
        return max(2.0 / self.map.z_actual.scale, 0.02)

    def _check_still(self, z: float, when: str = "") -> None:
        if self._last is not None and abs(z - self._last[1]) > self._tolerance_mm():
            stopped = self._last[1]
            raise HardwareError(
                f"{self.link.endpoint}: {self.map.z_actual.where()} (z actual): reads "
                f"{z:g} mm{when}, but the stage stopped at {stopped:g} mm: the device "
                "restarted or the stage moved on its own; a move is never resent automatically"
            )

    def verify(self) -> None:
        """After a reconnect: check that the device still holds the z target last written,
        the homed bit and (at rest) the z where the stage stopped; a move is never resent,
        so a difference is a :class:`HardwareError`."""
        when = " after a reconnect"
        if self._target is not None:
            sig = self.map.z_target
            got = self.link.read([("z target", sig)], retries=0)["z target"]
            want = decode(sig, encode(sig, self._target))
            if abs(got - want) > 0.5 / sig.scale:
                raise HardwareError(
                    f"{self.link.endpoint}: {sig.where()} (z target): reads {got:g} mm"
                    f"{when}, but {want:g} mm was commanded: the device restarted; a move is "
                    "never resent automatically"
                )
        status = self.link.read(self._poll, retries=0)
        self._check_homed(status, when)
        z = status.get("z actual")
        if z is None:
            z = self.link.read(self._actual, retries=0)["z actual"]
        self._check_still(z, when)

    def _fault(self, message: str) -> HardwareError:
        return HardwareError(f"{self.link.endpoint}: {self.map.fault.where()} (fault): {message}")

    def move_z(self, z_mm: float) -> float:
        """Move to ``z_mm``; return the z read back from the device after it arrived.

        A target beyond the travel raises :class:`TravelError` before anything is sent.
        A second move to the target of the last completed move sends nothing.
        """
        z = float(z_mm)
        lo, hi = self._travel
        where = f"{self.link.endpoint}: {self.map.z_target.where()} (z target)"
        if not math.isfinite(z) or not lo - _EPS_MM <= z <= hi + _EPS_MM:
            raise TravelError(
                f"{where}: move to z = {z_mm:g} mm refused before sending: the stage travel "
                f"is {lo:g} .. {hi:g} mm"
            )
        if self._last is not None and abs(self._last[0] - z) <= _EPS_MM:
            return self._last[1]
        self._last = None
        self._target = None
        self.link.write([("z target", self.map.z_target, z)])
        self._target = z
        self._command("move", self.map.commands.move)
        actual = self._wait(f"move to z = {z:g} mm", lambda st: True)
        self.moves += 1
        self._last = (z, actual)
        return actual

    def home(self) -> float:
        """Home the stage (command ``home``), wait until homed and still; return z."""
        self._last = None
        self._homed_seen = False  # homing clears the bit until it is done
        self._command("home", self.map.commands.home)
        return self._wait("homing", lambda st: st["homed"] > 0, need_in_position=False)

    def stop(self) -> None:
        """Command ``stop`` (safe to repeat)."""
        self._last = None
        self.link.write([("command", self.map.command, float(self.map.commands.stop))])

    def _command(self, name: str, code: int) -> None:
        sig = self.map.command
        # Never repeated: if the answer is lost the device may be moving already.
        try:
            self.link.request(
                f"{sig.where()} (command {name})",
                sig.table,
                sig.address,
                values=cast(list[int], encode(sig, float(code))),
                retry=False,
            )
        except ModbusExceptionError:
            raise
        except HardwareError as exc:
            # The answer was lost: when the device restarted, say that instead.
            restarted = self.link.diagnose()
            if restarted is not None:
                raise restarted from None
            raise exc from None

    def _wait(
        self,
        what: str,
        done: Callable[[dict[str, float]], bool],
        *,
        need_in_position: bool = True,
    ) -> float:
        deadline = time.monotonic() + self.move_timeout_s
        while True:
            status = self.read_status()
            self.polls += 1
            if status["fault"] > 0:
                self._safe_stop()
                raise self._fault(f"the stage reports a fault during the {what}")
            arrived = status["moving"] == 0 and (status["in_position"] > 0 or not need_in_position)
            if arrived and done(status):
                break
            if time.monotonic() >= deadline:
                self._safe_stop()
                z_now = status.get("z actual")
                if z_now is None:
                    try:
                        z_now = self.read_z()
                    except HardwareError:
                        z_now = None
                state = "still moving" if status["moving"] > 0 else "stopped, not in position"
                at = f", z actual {z_now:g} mm" if z_now is not None else ""
                raise HardwareError(
                    f"{self.link.endpoint}: {self.map.in_position.where()} (in position): "
                    f"{what} never arrived within {self.move_timeout_s:g} s ({state}{at})"
                )
            if self.poll_interval_s > 0:
                time.sleep(self.poll_interval_s)
        if self.settle_s > 0:
            time.sleep(self.settle_s)
        actual = status.get("z actual")
        return self.read_z() if actual is None else actual

    def _safe_stop(self) -> None:
        try:
            self.link.write(
                [("command", self.map.command, float(self.map.commands.stop))], retry=False
            )
        except HardwareError as exc:
            log.warning("%s: could not stop the stage: %s", self.link.endpoint, exc)


# -- cameras that follow the device ------------------------------------------------------
# The replay and simulated cameras with ``read_back=True``: they answer for the light
# state and z read back from the device (the light registers and the z actual), not for
# what was commanded. Reading them back also checks that the device still holds what
# was commanded (a restart that kept the connection); an OpenCV camera gets the same
# check before each grab from :class:`CheckedCamera`.


class CheckedCamera:
    """A camera whose every grab is preceded by reading the lights and the z back from
    the device (2 round trips), which raises :class:`HardwareError` when the device no
    longer holds what was commanded: no frame is taken on a reset station."""

    def __init__(self, camera: Any, lights: ModbusLights, stage: ModbusStage) -> None:
        self.camera = camera
        self.lights = lights
        self.stage = stage

    def grab(self) -> Any:
        self.lights.read_state()
        self.stage.read_z()
        return self.camera.grab()

    def __getattr__(self, name: str) -> Any:
        return getattr(self.camera, name)


# -- the station -------------------------------------------------------------------------


def _resolve(config_dir: Path, rel: str) -> Path:
    path = Path(rel)
    return path if path.is_absolute() else config_dir / path


def modbus_station(config: StationConfig, config_dir: str | Path = ".") -> Station:
    """Open the Modbus station of a station file (paths relative to ``config_dir``).

    Connects, switches the lights off, homes the stage when ``home_on_open``, and
    returns a :class:`Station` whose ``close()`` switches the lights off (best effort)
    and closes the connection. ``round_trips`` is a function returning the
    round trips so far; ``meta["link"]`` the :class:`ModbusLink`.
    """
    config_dir = Path(config_dir)
    mb = config.modbus
    cam = config.camera
    meta: dict[str, object] = {"backend": "modbus", "camera": cam.kind}
    black_level: float | None = None  # unknown for an OpenCV camera: a dark frame tells
    truth: dict[str, Any] | None = None
    stack = renderer = None
    travel = mb.travel_mm
    pixel_size = config.pixel_size_mm
    saturation = config.saturation
    if cam.replay is not None:
        from flexinspect.stack import open_stack

        stack = open_stack(
            _resolve(config_dir, cam.replay), max_image_pixels=config.limits.max_image_pixels
        )
        travel = travel or stack.z_range
        pixel_size = pixel_size or stack.pixel_size_mm
        saturation = saturation or stack.saturation
        meta.update(stack=str(stack.directory))
        black_level, truth = float(stack.black_level), stack.truth
    elif cam.simulated is not None:
        from flexinspect.sim.render import SceneRenderer
        from flexinspect.sim.scene import load_scene
        from flexinspect.sim.truth import scene_truth

        scene_path = _resolve(config_dir, cam.simulated)
        scene, _ = load_scene(scene_path)
        if len(scene.illumination.layers) != mb.n_layers:
            raise InputError(
                f"{scene_path}: the scene has {len(scene.illumination.layers)} LED layers "
                f"but the station's modbus.n_layers is {mb.n_layers}"
            )
        renderer = SceneRenderer(scene)
        travel = travel or scene.stage.travel_mm
        pixel_size = pixel_size or scene.camera.pixel_size_mm
        saturation = saturation or scene.sensor.saturation_value
        meta.update(scene=str(scene_path), bit_depth=scene.sensor.bit_depth)
        black_level, truth = float(scene.sensor.black_level), scene_truth(renderer)
    assert travel is not None and pixel_size is not None  # StationConfig checked opencv
    for name in ("z_target", "z_actual"):
        sig = getattr(mb.map, name)
        if sig.data_type in RANGE:
            rlo, rhi = RANGE[sig.data_type]
            if not rlo <= round(travel[0] * sig.scale) <= round(travel[1] * sig.scale) <= rhi:
                raise InputError(
                    f"travel {travel[0]:g} .. {travel[1]:g} mm does not fit {name} "
                    f"({sig.data_type} at {sig.scale:g} counts per mm)"
                )

    link = ModbusLink(mb)
    link.connect()
    try:
        lights = ModbusLights(link, mb.map, mb.n_layers, settle_s=mb.settle_lights_s)
        stage = ModbusStage(
            link,
            mb.map,
            (float(travel[0]), float(travel[1])),
            settle_s=mb.settle_move_s,
            poll_interval_s=mb.poll_interval_s,
            move_timeout_s=mb.move_timeout_s,
        )
        try:
            lights.off()
        except ModbusExceptionError as exc:
            hint = _OPENING_HINTS.get(exc.code)
            if hint is None:
                raise
            raise HardwareError(
                f"{exc} while opening the station ({hint.format(device_id=mb.device_id)})"
            ) from None
        except HardwareError as exc:
            if "no answer within" not in str(exc):
                raise
            raise HardwareError(
                f"{exc} while opening the station (is modbus.device_id {mb.device_id} the "
                "device's unit id, and is it a Modbus TCP device?)"
            ) from None
        status = stage.read_status()

        def check_after_reconnect() -> None:
            stage.verify()
            lights.restore()

        link.on_reconnect = check_after_reconnect
        if status["fault"] > 0 and not mb.home_on_open:
            raise stage._fault("the stage reports a fault (home it, or set home_on_open)")
        if mb.home_on_open:
            stage.home()
        camera: Any
        if stack is not None:
            from flexinspect.station.replay import ReplayCamera

            camera = ReplayCamera(stack, lights, stage, read_back=True)
        elif renderer is not None:
            from flexinspect.station.simulated import SimulatedCamera

            camera = SimulatedCamera(renderer, lights, stage, read_back=True)
        else:
            from flexinspect.station.opencv_camera import OpenCVCamera

            assert cam.opencv is not None
            camera = CheckedCamera(OpenCVCamera(cam.opencv), lights, stage)
            saturation = saturation or float(2**cam.opencv.bit_depth - 1)
    except BaseException:
        link.close()
        raise
    meta.update(
        endpoint=f"{mb.host}:{mb.port}",
        device_id=mb.device_id,
        link=link,
        lights_restored=lambda: lights.restored,
    )
    return Station(
        lights=lights,
        stage=stage,
        camera=camera,
        pixel_size_mm=float(pixel_size),
        name=config.name or f"modbus:{mb.host}:{mb.port}",
        saturation=float(saturation or 255.0),
        meta=meta,
        replay_counts=camera.counts if stack is not None else None,
        round_trips=lambda: link.round_trips,
        black_level=black_level,
        truth=truth,
    )
