"""A second, independent Modbus implementation of the default register map (tests only).

pyModbusTCP's ``ModbusServer`` with its ``DataBank`` and a small stage model of our own,
written from docs/station.md without flexinspect's config, codec or server code: the
words of a 32-bit value are split by hand (high word first), the status bits set by
hand. The client tests run against this server and against the pymodbus one, so that
addressing and word order are checked against two implementations.
"""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

from pyModbusTCP.constants import EXP_DATA_ADDRESS, EXP_NONE
from pyModbusTCP.server import DataBank, DataHandler, ModbusServer

# The default map (docs/station.md).
HR_LIGHTS = range(0, 8)
HR_Z_TARGET = 10  # int32 micrometres, high word first (10 = high, 11 = low)
HR_COMMAND = 12  # 1 move, 2 home, 0 stop
IR_Z_ACTUAL = 20  # int32 micrometres, high word first
IR_STATUS = 22  # bit 0 moving, 1 homed, 2 fault, 3 in position
MOVE, HOME, STOP = 1, 2, 0


def split_int32(value: int) -> list[int]:
    value &= 0xFFFFFFFF
    return [value >> 16, value & 0xFFFF]


def join_int32(high: int, low: int) -> int:
    value = (high << 16) | low
    return value - (1 << 32) if value & 0x80000000 else value


@dataclass
class AltStage:
    """Linear motion at a constant speed, in micrometres; computed when read."""

    z_um: int = 0
    speed_um_s: float = 50_000.0
    travel_um: tuple[int, int] = (-5_000, 15_000)
    homed: bool = True
    fault: bool = False
    stalled_after: int | None = None
    fault_on_move: int | None = None
    moves: int = 0
    _from: int = 0
    _to: int = 0
    _t0: float = 0.0
    _moving: bool = False
    _stall: bool = False
    lock: threading.Lock = field(default_factory=threading.Lock)

    def command(self, code: int, target_um: int) -> None:
        with self.lock:
            self._update()
            if code == STOP:
                self._moving = False
                return
            if code == HOME:
                self.fault = False
                target_um = 0
            elif code == MOVE:
                lo, hi = self.travel_um
                if self.fault or not lo <= target_um <= hi:
                    self.fault = True
                    return
                self.moves += 1
                if self.fault_on_move == self.moves:
                    self.fault = True
                    return
            else:
                return
            self._stall = self.stalled_after is not None and self.moves > self.stalled_after
            self._from, self._to, self._t0, self._moving = (
                self.z_um,
                target_um,
                time.monotonic(),
                True,
            )

    def _update(self) -> None:
        if not self._moving:
            return
        done = int(self.speed_um_s * (time.monotonic() - self._t0))
        dist = abs(self._to - self._from)
        step = 1 if self._to >= self._from else -1
        if self._stall:
            self.z_um = self._from + step * min(done, dist // 2)
        elif done >= dist:
            self.z_um, self._moving = self._to, False
            self.homed = True
        else:
            self.z_um = self._from + step * done

    def status_word(self) -> int:
        with self.lock:
            self._update()
            in_position = not self._moving and not self.fault and self.z_um == self._to
            return (
                (1 if self._moving else 0)
                | (2 if self.homed else 0)
                | (4 if self.fault else 0)
                | (8 if in_position else 0)
            )


class _Handler(DataHandler):
    def __init__(self, bank: DataBank, stage: AltStage, exceptions: set[int]) -> None:
        super().__init__(data_bank=bank)
        self.stage = stage
        self.exceptions = exceptions
        self.requests = 0

    def _bad(self, address: int, count: int) -> bool:
        return any(a in self.exceptions for a in range(address, address + count))

    def write_h_regs(self, address, words_l, srv_info):
        self.requests += 1
        if self._bad(address, len(words_l)):
            return DataHandler.Return(exp_code=EXP_DATA_ADDRESS)
        result = super().write_h_regs(address, words_l, srv_info)
        if result.exp_code == EXP_NONE and address <= HR_COMMAND < address + len(words_l):
            high, low = self.data_bank.get_holding_registers(HR_Z_TARGET, 2)
            code = self.data_bank.get_holding_registers(HR_COMMAND, 1)[0]
            self.stage.command(code, join_int32(high, low))
        return result

    def read_h_regs(self, address, count, srv_info):
        self.requests += 1
        if self._bad(address, count):
            return DataHandler.Return(exp_code=EXP_DATA_ADDRESS)
        return super().read_h_regs(address, count, srv_info)

    def read_i_regs(self, address, count, srv_info):
        self.requests += 1
        if self._bad(address, count):
            return DataHandler.Return(exp_code=EXP_DATA_ADDRESS)
        status = self.stage.status_word()
        self.data_bank.set_input_registers(IR_Z_ACTUAL, split_int32(self.stage.z_um))
        self.data_bank.set_input_registers(IR_STATUS, [status])
        return super().read_i_regs(address, count, srv_info)


class AltServer:
    """The pyModbusTCP station on 127.0.0.1 and a free port; ``stop()`` drops it."""

    def __init__(self, stage: AltStage | None = None) -> None:
        self.stage = stage or AltStage()
        self.exceptions: set[int] = set()
        self.bank = DataBank(coils_size=16, d_inputs_size=16, h_regs_size=32, i_regs_size=32)
        self.handler = _Handler(self.bank, self.stage, self.exceptions)
        self.server = ModbusServer("127.0.0.1", 0, no_block=True, data_hdl=self.handler)

    def start(self) -> AltServer:
        self.server.start()
        return self

    @property
    def port(self) -> int:
        return int(self.server._service.server_address[1])  # bound to port 0: the real one

    def stop(self) -> None:
        self.server.stop()

    def holding(self, address: int, count: int) -> list[int]:
        return list(self.bank.get_holding_registers(address, count))


# -- one handle over both implementations, for parametrized tests -----------------------

KINDS = ("pymodbus", "pyModbusTCP")


class Served:
    """What a test needs of a running server, whichever implementation it is."""

    def __init__(self, kind: str, port: int, impl: object) -> None:
        self.kind = kind
        self.port = port
        self.impl = impl

    def stop(self) -> None:
        self.impl.stop()  # type: ignore[attr-defined]

    @property
    def requests(self) -> int:
        if isinstance(self.impl, AltServer):
            return self.impl.handler.requests
        return int(self.impl.state.requests)  # type: ignore[attr-defined]

    def stall_after(self, moves: int) -> None:
        if isinstance(self.impl, AltServer):
            self.impl.stage.stalled_after = moves
        else:
            self.impl.faults.stall_after_moves = moves  # type: ignore[attr-defined]

    def fault_on_move(self, move: int) -> None:
        if isinstance(self.impl, AltServer):
            self.impl.stage.fault_on_move = move
        else:
            self.impl.faults.fault_on_move = move  # type: ignore[attr-defined]

    def exception_at(self, address: int) -> None:
        if isinstance(self.impl, AltServer):
            self.impl.exceptions.add(address)
        else:
            faults = self.impl.faults  # type: ignore[attr-defined]
            faults.exception_registers = faults.exception_registers | {address}


def raw_client(port: int):
    """A pyModbusTCP client: reads registers without flexinspect's codec."""
    from pyModbusTCP.client import ModbusClient

    return ModbusClient(host="127.0.0.1", port=port, unit_id=1, timeout=2.0, auto_open=True)


@contextlib.contextmanager
def serve(
    kind: str, travel_mm: tuple[float, float] = (-2.0, 8.0), speed_mm_s: float = 50.0
) -> Iterator[Served]:
    """Start the default map on 127.0.0.1 and a free port with the given implementation."""
    if kind == "pyModbusTCP":
        stage = AltStage(
            speed_um_s=speed_mm_s * 1000,
            travel_um=(round(travel_mm[0] * 1000), round(travel_mm[1] * 1000)),
        )
        alt = AltServer(stage).start()
        try:
            yield Served(kind, alt.port, alt)
        finally:
            alt.stop()
        return
    from flexinspect.station.config import ModbusConfig
    from flexinspect.station.modbus_server import running_server

    config = ModbusConfig.model_validate({"map": "default", "travel_mm": list(travel_mm)})
    with running_server(config, speed_mm_s=speed_mm_s) as server:
        yield Served(kind, server.port, server)
