"""The station file: a Modbus TCP device for lights and stage, and a camera.

A station file (YAML, validated by :class:`StationConfig`, ``flexinspect schema station``)
says where the PLC or motion/lighting controller is, how its registers map onto the
station's signals, and which camera to use. The smallest one is::

    modbus: {host: 127.0.0.1, port: 1502, device_id: 1, map: default}
    camera: {replay: path/to/stack}

Everything else has a default. ``map`` is ``default`` (:data:`DEFAULT_MAP`, documented in
``docs/station.md``), a full register map, or ``{base: default, <signal>: {...}}`` that
overrides some signals of the default map (the fields of each overridden signal merge into
the base signal's).

A *signal* is one value on the device: its table (``coil``, ``discrete_input``,
``holding_register``, ``input_register``), its address (0-based, as on the wire), its data
type and word order (``big`` = high word first), its scale (counts per unit: per percent
for a light, per mm for a z) and, for a status bit inside a register, its ``bit``.

Nothing here imports pymodbus: the client is :mod:`flexinspect.station.modbus`.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveFloat,
    field_validator,
    model_validator,
)

from flexinspect.images import DEFAULT_MAX_IMAGE_PIXELS, MAX_IMAGE_PIXELS_LIMIT
from flexinspect.yamlio import YamlDocument, load_model

Table = Literal["coil", "discrete_input", "holding_register", "input_register"]
DataType = Literal["uint16", "int16", "uint32", "int32", "float32"]
WordOrder = Literal["big", "little"]

#: Registers per value of each data type.
WIDTH: dict[str, int] = {"uint16": 1, "int16": 1, "uint32": 2, "int32": 2, "float32": 2}
#: The range of the integer data types.
RANGE: dict[str, tuple[int, int]] = {
    "uint16": (0, 0xFFFF),
    "int16": (-0x8000, 0x7FFF),
    "uint32": (0, 0xFFFFFFFF),
    "int32": (-0x80000000, 0x7FFFFFFF),
}
#: Words people read, for messages: ``holding register 10``.
TABLE_WORDS: dict[str, str] = {
    "coil": "coil",
    "discrete_input": "discrete input",
    "holding_register": "holding register",
    "input_register": "input register",
}
BIT_TABLES = ("coil", "discrete_input")
#: A run's overall deadline (``run_deadline_s``), the default of every station.
DEFAULT_RUN_DEADLINE_S = 3600.0
MAX_RUN_DEADLINE_S = 86400.0
WRITABLE_TABLES = ("coil", "holding_register")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class Signal(_Strict):
    """One value on the Modbus device."""

    table: Table = Field(description="Modbus table the value lives in.")
    address: int = Field(ge=0, le=0xFFFF, description="0-based address, as on the wire.")
    data_type: DataType = Field("uint16", description="Register data type.")
    word_order: WordOrder = Field(
        "big", description="Order of the 16-bit words of a 32-bit value; big = high word first."
    )
    scale: PositiveFloat = Field(
        1.0, description="Counts per unit: per percent for a light, per mm for a z."
    )
    bit: int | None = Field(
        None, ge=0, le=15, description="For a status bit inside a register: its bit number."
    )

    @model_validator(mode="after")
    def _check(self) -> Signal:
        if self.table in BIT_TABLES and self.bit is not None:
            raise ValueError(f"bit: a {TABLE_WORDS[self.table]} is a single bit already")
        if self.bit is not None and WIDTH[self.data_type] != 1:
            raise ValueError("bit: a status bit needs a 16-bit register (uint16 or int16)")
        if self.address + self.width - 1 > 0xFFFF:
            raise ValueError(f"address: {self.address} + {self.width} registers is beyond 65535")
        return self

    @property
    def width(self) -> int:
        """How many registers (or bits) the value takes."""
        return 1 if self.table in BIT_TABLES else WIDTH[self.data_type]

    @property
    def last(self) -> int:
        return self.address + self.width - 1

    def where(self) -> str:
        """``holding register 10`` / ``holding registers 10-11`` / ``input register 22 bit 3``."""
        words = TABLE_WORDS[self.table]
        if self.width > 1:
            return f"{words}s {self.address}-{self.last}"
        out = f"{words} {self.address}"
        if self.bit is not None:
            out += f" bit {self.bit}"
        return out


class Commands(_Strict):
    """Values written to the command signal."""

    move: int = Field(1, ge=0, le=0xFFFF, description="Move to the z target.")
    home: int = Field(2, ge=0, le=0xFFFF, description="Home the stage.")
    stop: int = Field(0, ge=0, le=0xFFFF, description="Stop the stage.")

    @model_validator(mode="after")
    def _distinct(self) -> Commands:
        if len({self.move, self.home, self.stop}) != 3:
            raise ValueError("move, home and stop need three different values")
        return self


#: Signal names of a map, in the order of the docs: (field, what people call it).
LIGHT_FIELDS = ("backlight", "leds", "diffusers", "projector")
STAGE_FIELDS = ("z_target", "z_actual", "command", "moving", "homed", "fault", "in_position")
STATUS_FIELDS = ("moving", "homed", "fault", "in_position")


class RegisterMap(_Strict):
    """Where each signal of the station lives on the Modbus device."""

    backlight: Signal
    leds: tuple[Signal, ...] = Field(min_length=1, description="One per LED layer, layer 1 first.")
    diffusers: tuple[Signal, ...] = Field(
        min_length=1, description="One per LED layer, layer 1 first."
    )
    projector: Signal
    z_target: Signal
    z_actual: Signal
    command: Signal
    moving: Signal
    homed: Signal
    fault: Signal
    in_position: Signal
    commands: Commands = Field(default_factory=Commands)

    @model_validator(mode="after")
    def _check(self) -> RegisterMap:
        if len(self.leds) != len(self.diffusers):
            raise ValueError(
                f"leds has {len(self.leds)} signals but diffusers has {len(self.diffusers)}; "
                "expected one of each per LED layer"
            )
        for name, sig in self.light_signals():
            if sig.table not in WRITABLE_TABLES:
                raise ValueError(f"{name}: a light must be a coil or a holding register")
            if sig.bit is not None:
                raise ValueError(f"{name}: a light cannot be a bit of a register")
        for name in ("z_target", "command"):
            sig = getattr(self, name)
            if sig.table != "holding_register" or sig.bit is not None:
                raise ValueError(f"{name}: must be a holding register (not a bit)")
        if self.z_actual.table not in ("holding_register", "input_register") or (
            self.z_actual.bit is not None
        ):
            raise ValueError("z_actual: must be an input or holding register (not a bit)")
        if self.command.data_type not in ("uint16", "int16"):
            raise ValueError("command: must be a 16-bit register (uint16 or int16)")
        for name in STATUS_FIELDS:
            sig = getattr(self, name)
            if sig.table not in BIT_TABLES and sig.bit is None:
                raise ValueError(
                    f"{name}: a status in a register needs its bit (0-15), e.g. bit: 0"
                )
        for name in ("z_target", "z_actual"):
            sig = getattr(self, name)
            if sig.data_type in RANGE and RANGE[sig.data_type][1] / sig.scale < 1.0:
                raise ValueError(
                    f"{name}: {sig.data_type} at {sig.scale:g} counts per mm cannot hold 1 mm"
                )
        self._check_overlaps()
        return self

    def light_signals(self) -> list[tuple[str, Signal]]:
        """``[(name, signal)]`` of every light source, in register-map order."""
        out = [("backlight", self.backlight)]
        out += [(f"led {k}", s) for k, s in enumerate(self.leds, start=1)]
        out += [(f"diffuser {k}", s) for k, s in enumerate(self.diffusers, start=1)]
        out.append(("projector", self.projector))
        return out

    def stage_signals(self) -> list[tuple[str, Signal]]:
        return [(name.replace("_", " "), getattr(self, name)) for name in STAGE_FIELDS]

    def signals(self) -> list[tuple[str, Signal]]:
        return self.light_signals() + self.stage_signals()

    def _check_overlaps(self) -> None:
        # A register may carry several status bits (each its own bit); otherwise no two
        # signals share an address of the same table.
        owner: dict[tuple[str, int], tuple[str, Signal]] = {}
        for name, sig in self.signals():
            for addr in range(sig.address, sig.last + 1):
                key = (sig.table, addr)
                if key not in owner:
                    owner[key] = (name, sig)
                    continue
                other_name, other = owner[key]
                if sig.bit is not None and other.bit is not None and sig.bit != other.bit:
                    owner[key] = (name, sig)
                    continue
                raise ValueError(
                    f"{TABLE_WORDS[sig.table]} {addr}"
                    + (f" bit {sig.bit}" if sig.bit is not None and sig.bit == other.bit else "")
                    + f" is used by both {other_name} and {name}"
                )

    def check_levels(self) -> None:
        """Every light's 100 % must fit its data type (raises ValueError)."""
        for name, sig in self.light_signals():
            if sig.table == "holding_register" and sig.data_type in RANGE:
                hi = RANGE[sig.data_type][1]
                if round(100 * sig.scale) > hi:
                    raise ValueError(
                        f"{name}: 100 % at {sig.scale:g} counts per percent is "
                        f"{round(100 * sig.scale)}, beyond the {sig.data_type} range"
                    )


def _hr(address: int, **extra: Any) -> dict[str, Any]:
    return {"table": "holding_register", "address": address, **extra}


#: The default register map (docs/station.md, "Default register map"), as data.
DEFAULT_MAP: dict[str, Any] = {
    "backlight": _hr(0, scale=10),
    "leds": [_hr(1, scale=10), _hr(2, scale=10), _hr(3, scale=10)],
    "diffusers": [_hr(4, scale=10), _hr(5, scale=10), _hr(6, scale=10)],
    "projector": _hr(7, scale=10),
    "z_target": _hr(10, data_type="int32", word_order="big", scale=1000),
    "command": _hr(12),
    "z_actual": {
        "table": "input_register",
        "address": 20,
        "data_type": "int32",
        "word_order": "big",
        "scale": 1000,
    },
    "moving": {"table": "input_register", "address": 22, "bit": 0},
    "homed": {"table": "input_register", "address": 22, "bit": 1},
    "fault": {"table": "input_register", "address": 22, "bit": 2},
    "in_position": {"table": "input_register", "address": 22, "bit": 3},
    "commands": {"move": 1, "home": 2, "stop": 0},
}

MAPS: dict[str, dict[str, Any]] = {"default": DEFAULT_MAP}


def _expand_map(value: Any) -> Any:
    """``default`` -> the default map's data; ``{base: default, ...}`` -> merged data."""
    if isinstance(value, str):
        if value not in MAPS:
            raise ValueError(
                f"unknown register map; expected {', '.join(map(repr, MAPS))} or a mapping "
                "of signals"
            )
        return copy.deepcopy(MAPS[value])
    if isinstance(value, dict) and "base" in value:
        base_name = value["base"]
        if not isinstance(base_name, str) or base_name not in MAPS:
            raise ValueError(
                f"base: unknown register map {base_name!r}; expected {', '.join(map(repr, MAPS))}"
            )
        merged = copy.deepcopy(MAPS[base_name])
        for key, override in value.items():
            if key == "base":
                continue
            if isinstance(override, dict) and isinstance(merged.get(key), dict):
                merged[key] = {**merged[key], **override}
            else:
                merged[key] = override
        return merged
    return value


class ModbusConfig(_Strict):
    """The Modbus TCP device that drives the lights and the z stage."""

    host: str = Field("127.0.0.1", description="Host name or IP address of the device.")
    port: int = Field(502, ge=1, le=65535, description="TCP port.")
    device_id: int = Field(1, ge=0, le=255, description="Modbus unit (device) id.")
    timeout_s: float = Field(1.0, gt=0, le=60, description="Time-out of one request, in (0, 60] s.")
    retries: int = Field(
        2,
        ge=0,
        le=10,
        description="Reconnects and retries of a request that is safe to repeat, 0-10.",
    )
    retry_delay_s: float = Field(0.2, ge=0, le=10, description="Pause before a reconnect, 0-10 s.")
    map: RegisterMap = Field(
        description="'default', a full register map, or {base: default, <signal>: ...}."
    )
    n_layers: int = Field(3, ge=1, le=16, description="LED ring layers of the station.")
    travel_mm: tuple[float, float] | None = Field(
        None,
        description="Lowest and highest z; defaults to the replay stack's or scene's range.",
    )
    settle_move_s: float = Field(
        0.05, ge=0, le=10, description="Pause after a move arrived, 0-10 s."
    )
    settle_lights_s: float = Field(
        0.02, ge=0, le=10, description="Pause after a light change, 0-10 s."
    )
    poll_interval_s: float = Field(
        0.01, ge=0.001, le=10, description="Pause between status polls of a move, 1 ms-10 s."
    )
    move_timeout_s: float = Field(
        10.0, gt=0, le=600, description="Longest a move may take, in (0, 600] s."
    )
    home_on_open: bool = Field(False, description="Home the stage when the station opens.")

    @field_validator("map", mode="before")
    @classmethod
    def _map(cls, value: Any) -> Any:
        return _expand_map(value)

    @model_validator(mode="after")
    def _check(self) -> ModbusConfig:
        if len(self.map.leds) < self.n_layers:
            raise ValueError(
                f"n_layers is {self.n_layers} but the register map has "
                f"{len(self.map.leds)} LED layers"
            )
        self.map.check_levels()
        if self.travel_mm is not None:
            lo, hi = self.travel_mm
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError("travel_mm must be [lowest, highest] with lowest < highest")
            for name in ("z_target", "z_actual"):
                sig = getattr(self.map, name)
                if sig.data_type in RANGE:
                    rlo, rhi = RANGE[sig.data_type]
                    if not (rlo <= round(lo * sig.scale) and round(hi * sig.scale) <= rhi):
                        raise ValueError(
                            f"travel_mm {lo:g} .. {hi:g} mm does not fit {name} "
                            f"({sig.data_type} at {sig.scale:g} counts per mm)"
                        )
        return self


class OpenCVCamera(_Strict):
    """A camera read through ``cv2.VideoCapture``."""

    device: int | str = Field(0, description="Device index, or a URL / file / pipeline.")
    exposure: float | None = Field(None, description="CAP_PROP_EXPOSURE (driver units).")
    resolution: tuple[int, int] | None = Field(None, description="[width, height] in pixels.")
    backend: str | None = Field(None, description="cv2 capture API, e.g. 'V4L2', 'FFMPEG'.")
    warmup_frames: int = Field(2, ge=0, le=100, description="Frames dropped after opening.")
    bit_depth: Literal[8, 16] = Field(8, description="Bits per pixel of the frames.")

    @field_validator("resolution")
    @classmethod
    def _resolution(cls, value: tuple[int, int] | None) -> tuple[int, int] | None:
        if value is not None and (value[0] <= 0 or value[1] <= 0):
            raise ValueError("resolution must be [width, height], both > 0")
        return value


class CameraConfig(_Strict):
    """Exactly one of ``replay``, ``simulated`` or ``opencv``."""

    replay: str | None = Field(
        None, description="A recorded stack (relative to the station file's directory)."
    )
    simulated: str | None = Field(
        None, description="A scene file (relative to the station file's directory)."
    )
    opencv: OpenCVCamera | None = None

    @model_validator(mode="after")
    def _one(self) -> CameraConfig:
        given = [k for k in ("replay", "simulated", "opencv") if getattr(self, k) is not None]
        if len(given) != 1:
            got = " and ".join(given) if given else "none"
            raise ValueError(f"give exactly one of replay, simulated or opencv (got {got})")
        return self

    @property
    def kind(self) -> Literal["replay", "simulated", "opencv"]:
        if self.replay is not None:
            return "replay"
        if self.simulated is not None:
            return "simulated"
        return "opencv"


class Limits(_Strict):
    """Limits on what the station reads."""

    max_image_pixels: int = Field(
        DEFAULT_MAX_IMAGE_PIXELS,
        ge=1,
        le=MAX_IMAGE_PIXELS_LIMIT,
        description="Largest image (width x height) decoded from a file, checked from its "
        "header before decoding.",
    )


class StationConfig(_Strict):
    """A station file: the Modbus device, the camera, the optics."""

    modbus: ModbusConfig
    camera: CameraConfig
    run_deadline_s: float = Field(
        DEFAULT_RUN_DEADLINE_S,
        gt=0,
        le=MAX_RUN_DEADLINE_S,
        description="Longest a run on the station may take, in (0, 86400] s; past it every "
        "station operation fails as on a fault.",
    )
    pixel_size_mm: PositiveFloat | None = Field(
        None,
        description="Object-side size of one pixel; required for opencv, else from the "
        "stack or scene.",
    )
    saturation: PositiveFloat | None = Field(
        None, description="Largest DN of the camera; default from the stack, scene or bit depth."
    )
    name: str | None = Field(None, description="Name of the station, for reports.")
    limits: Limits = Field(default_factory=Limits)

    @model_validator(mode="after")
    def _opencv(self) -> StationConfig:
        if self.camera.opencv is not None:
            missing = []
            if self.pixel_size_mm is None:
                missing.append("pixel_size_mm")
            if self.modbus.travel_mm is None:
                missing.append("modbus.travel_mm")
            if missing:
                raise ValueError(
                    f"an opencv camera needs {' and '.join(missing)} (nothing to take them from)"
                )
        return self


def load_station(path: str | Path) -> tuple[StationConfig, YamlDocument]:
    """Read and validate a station file.

    Raises
    ------
    InputError
        One line ``file:line:col: field: message`` (exit status 2).
    """
    return load_model(path, StationConfig, what="station file")


def station_json_schema() -> dict[str, Any]:
    """The JSON Schema of a station file, generated from :class:`StationConfig`."""
    schema = StationConfig.model_json_schema()
    schema["$id"] = "https://flexinspect.invalid/schema/station-1.json"
    schema["title"] = "flexinspect station"
    modbus = schema["$defs"]["ModbusConfig"]["properties"]
    modbus["map"] = {
        "description": modbus["map"].get("description", ""),
        "anyOf": [
            {"enum": sorted(MAPS)},
            {"$ref": "#/$defs/RegisterMap"},
            {
                "type": "object",
                "description": "A named map with some signals overridden.",
                "properties": {"base": {"enum": sorted(MAPS)}},
                "required": ["base"],
            },
        ],
    }
    return schema
