"""Hostile inputs: does every bad input get one clear line and the right exit status?

Runs a table of hostile inputs (recipes, scenes, station files, stacks, images, flags,
outputs, signals and misbehaving Modbus devices) through the ``flexinspect`` command line,
each case in a fresh temporary directory that it writes its own input files into (copies
of the repository's ``recipes/`` and ``fixtures/``, never the repository itself), and
prints, per case, the exit status, the stderr lines, the wall time and the child's peak
memory (the VmHWM of that one child's program, sampled while it runs).

The goal (issue 8): every case gets its expected exit status (2 for bad input, 3 for a
station fault, 128 + N for signal N) with exactly one stderr line (progress lines are
allowed only in cases that run the procedure), in under 2 s and 300 MB, and passes its
extra checks (inputs byte-identical afterwards, a report kept with ``interrupted: true``,
stdout is JSON, ...). A case that hangs is killed after ``--timeout`` seconds (a failure).
For a signal case the time is the time from the signal to the exit.

Usage: ``python bench/hostile.py [--only SUBSTR]... [--json OUT] [--check] [--jobs N]
[--timeout S] [--list]``. Exit status 0 always (a benchmark), unless ``--check``: then 1
when a case misses the goal.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import stat
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent

GOAL_S = 2.0
GOAL_MB = 300.0
#: A case is killed when its memory passes this (the benchmark must not take the machine).
KILL_MB = 2000.0
PAGE = os.sysconf("SC_PAGE_SIZE")
CATEGORIES = (
    "recipe",
    "scene",
    "station",
    "station/Modbus",
    "stack",
    "image",
    "flags",
    "outputs",
    "signals",
)
#: Lines a run prints on stderr while it works (allowed where a case runs the procedure).
PROGRESS = re.compile(
    r"^(segmented \d+ object|chip \d+/\d+ |\d+ chip\(s\): |recorded |rejected |"
    r"  |warning: |note: )"
)


# --------------------------------------------------------------------------- cases


@dataclass(frozen=True)
class Ctx:
    """Where a case writes its files (its working directory) and the port of its device."""

    dir: Path
    port: int = 1


Setup = Callable[[Ctx], None]


@dataclass
class Outcome:
    """What a check sees: the case directory, its files before the run, the output."""

    dir: Path
    before: dict[str, tuple[Any, ...]]
    code: int | None
    stdout: bytes
    stderr: str


Check = Callable[[Outcome], str | None]  # None when fine, else what is wrong


@dataclass(frozen=True)
class Case:
    """One hostile input: files, the command line, and what it should get."""

    name: str
    category: str
    setup: Setup
    argv: tuple[str, ...]
    expect: int
    checks: tuple[Check, ...] = ()
    lines: int = 1  # error lines expected on stderr
    progress: bool = False  # the case runs the procedure: progress lines are allowed
    signal: int | None = None  # sent once the run has printed its first progress line
    device: str | None = None  # "closed", a MiniDevice kind, or "serve" (station serve)
    serve_args: tuple[str, ...] = ()
    inputs_unchanged: bool = True
    note: str = ""


# ---- setup helpers: each returns a function of the case's Ctx


def steps(*fns: Setup) -> Setup:
    def run(ctx: Ctx) -> None:
        for fn in fns:
            fn(ctx)

    return run


def copy(src: str, dst: str) -> Setup:
    """Copy a file or directory of the repository into the case directory."""

    def run(ctx: Ctx) -> None:
        s, t = ROOT / src, ctx.dir / dst
        t.parent.mkdir(parents=True, exist_ok=True)
        if s.is_dir():
            shutil.copytree(s, t)
        else:
            shutil.copyfile(s, t)

    return run


def write(name: str, content: str | bytes | Callable[[Ctx], str | bytes]) -> Setup:
    def run(ctx: Ctx) -> None:
        data = content(ctx) if callable(content) else content
        p = ctx.dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            p.write_text(data, encoding="utf-8")
        else:
            p.write_bytes(data)

    return run


def edit(name: str, old: str, new: str | Callable[[Ctx], str], count: int = 1) -> Setup:
    """Replace ``old`` in a case file (which must contain it: fixtures drift)."""

    def run(ctx: Ctx) -> None:
        p = ctx.dir / name
        text = p.read_text(encoding="utf-8")
        if old not in text:
            raise AssertionError(f"{name} does not contain {old!r}")
        p.write_text(text.replace(old, new(ctx) if callable(new) else new, count), "utf-8")

    return run


def append(name: str, text: str) -> Setup:
    def run(ctx: Ctx) -> None:
        with (ctx.dir / name).open("a", encoding="utf-8") as f:
            f.write(text)

    return run


def mkdir(name: str) -> Setup:
    return lambda ctx: (ctx.dir / name).mkdir(parents=True, exist_ok=True)


def mkfifo(name: str) -> Setup:
    return lambda ctx: os.mkfifo(ctx.dir / name)


def symlink(name: str, target: str) -> Setup:
    return lambda ctx: os.symlink(target, ctx.dir / name)


def hardlink(name: str, target: str) -> Setup:
    return lambda ctx: os.link(ctx.dir / target, ctx.dir / name)


def remove(name: str) -> Setup:
    return lambda ctx: (ctx.dir / name).unlink()


def frame(fn: Callable[[bytes], bytes], name: str = "st/frames/0002.png") -> Setup:
    """Rewrite a frame's bytes."""

    def run(ctx: Ctx) -> None:
        p = ctx.dir / name
        p.write_bytes(fn(p.read_bytes()))

    return run


def cv2_frame(fn: Callable[[Any], Any], name: str = "st/frames/0002.png") -> Setup:
    """Rewrite a frame through OpenCV: ``fn(image) -> image``, written as ``name``."""

    def run(ctx: Ctx) -> None:
        import cv2

        src = ctx.dir / "st/frames/0002.png"
        img = cv2.imread(str(src), cv2.IMREAD_UNCHANGED)
        if not cv2.imwrite(str(ctx.dir / name), fn(img)):
            raise AssertionError(f"cv2 could not write {name}")

    return run


def png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def png_bomb(width: int, height: int) -> bytes:
    """A tiny PNG whose header declares ``width x height`` 8-bit grey pixels."""
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + png_chunk(b"IHDR", ihdr)
        + png_chunk(b"IDAT", zlib.compress(b"\0" * 64))
        + png_chunk(b"IEND", b"")
    )


def billion_laughs(levels: int = 9) -> str:
    lines = ['a0: &a0 ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, levels):
        refs = ",".join([f"*a{i - 1}"] * 9)
        lines.append(f"a{i}: &a{i} [{refs}]")
    return "\n".join(lines) + "\n"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def station_text(camera: str = "{replay: st}", extra: str = "") -> Callable[[Ctx], str]:
    def text(ctx: Ctx) -> str:
        return (
            f"modbus: {{host: 127.0.0.1, port: {ctx.port}, device_id: 1, map: default, "
            f"timeout_s: 0.5, retries: 0{extra}}}\ncamera: {camera}\n"
        )

    return text


# ---- checks


def says(*parts: str) -> Check:
    """The first error line contains each of ``parts``."""

    def check(o: Outcome) -> str | None:
        first = next((ln for ln in o.stderr.splitlines() if not PROGRESS.match(ln)), "")
        missing = [p for p in parts if p not in first]
        return f"error line lacks {missing}" if missing else None

    check.__name__ = f"says{parts}"
    return check


def says_at(name: str, key: str, nth: int = 1) -> Check:
    """The error line names ``name:N:`` where N is the line of the ``nth`` occurrence of
    ``key`` in that file."""

    def check(o: Outcome) -> str | None:
        lines = (o.dir / name).read_text(encoding="utf-8", errors="replace").splitlines()
        found = [i + 1 for i, ln in enumerate(lines) if key in ln]
        if len(found) < nth:
            return f"{key!r} not in {name} {nth} time(s)"
        return says(f"{name}:{found[nth - 1]}:")(o)

    return check


def stdout_json(o: Outcome) -> str | None:
    try:
        json.loads(o.stdout)
    except ValueError as exc:
        return f"stdout is not JSON ({exc})"
    return None


def no_file(name: str) -> Check:
    def check(o: Outcome) -> str | None:
        return f"{name} was written" if os.path.lexists(o.dir / name) else None

    return check


def report(name: str, **want: Any) -> Check:
    """``name`` is a JSON report whose fields have the given values (``error`` and
    ``message``: a substring; ``chips``: a count)."""

    def check(o: Outcome) -> str | None:
        try:
            data = json.loads((o.dir / name).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            return f"no report {name} ({type(exc).__name__})"
        for key, value in want.items():
            got = data.get(key)
            if key in ("error", "message"):
                if value not in str(got):
                    return f"{name}: {key} is {got!r}, expected it to contain {value!r}"
            elif key == "chips":
                if not isinstance(got, list) or len(got) != value:
                    return f"{name}: {len(got or [])} chips, expected {value}"
            elif got != value:
                return f"{name}: {key} is {got!r}, expected {value!r}"
        return None

    return check


def snapshot(d: Path) -> dict[str, tuple[Any, ...]]:
    """Every entry below ``d`` (symbolic links and FIFOs not followed, never opened)."""
    out: dict[str, tuple[Any, ...]] = {}
    for top, dirs, files in os.walk(d, followlinks=False):
        for name in dirs + files:
            p = Path(top) / name
            st = p.lstat()
            rel = str(p.relative_to(d))
            if stat.S_ISLNK(st.st_mode):
                out[rel] = ("link", os.readlink(p))
            elif stat.S_ISREG(st.st_mode):
                out[rel] = ("file", hashlib.sha256(p.read_bytes()).hexdigest())
            else:
                out[rel] = (stat.S_IFMT(st.st_mode),)
    return out


def unchanged(o: Outcome) -> str | None:
    after = snapshot(o.dir)
    changed = [k for k, v in o.before.items() if after.get(k) != v]
    if changed:
        more = f" (+{len(changed) - 3})" if len(changed) > 3 else ""
        return "inputs changed: " + ", ".join(changed[:3]) + more
    return None


# ---- the table

R, S, E = "r.yaml", "scene.yaml", "empty.yaml"
RECIPES = ("soic-8.yaml", "chip-1206.yaml", "alcap-6.3.yaml")
recipe = copy("recipes/soic-8.yaml", R)
scene = copy("fixtures/scenes/small-three-parts.yaml", S)
empty = copy("fixtures/scenes/inspect-empty.yaml", E)
stack = copy("fixtures/stacks/two-heights", "st")
all_recipes = steps(*(copy(f"recipes/{n}", n) for n in RECIPES))
RUN_EMPTY = ("run", R, "--simulate", E, "--out", "out.json", "--quiet")
RUN_SCENE = ("run", R, "--simulate", S, "--out", "out.json", "--quiet")
CURVE = ("curve", "st")

SOIC = (ROOT / "recipes/soic-8.yaml").read_text(encoding="utf-8")
PITCH = "pitch_mm: {min: 1.22, nom: 1.27, max: 1.32}"
WIDTH = "width_mm: {min: 0.31, nom: 0.41, max: 0.51}"
LENGTH = "length_mm: {min: 0.85, nom: 1.05, max: 1.25}"


def bad_recipe(
    name: str, old: str, new: str, key: str | None = None, nth: int = 1, **kw: Any
) -> Case:
    """A copy of soic-8 with one edit, run on the empty scene."""
    checks: tuple[Check, ...] = (says_at(R, key, nth),) if key else (says(R),)
    return Case(name, "recipe", steps(recipe, empty, edit(R, old, new)), RUN_EMPTY, 2, checks, **kw)


def recipe_file(name: str, content: str | bytes, *checks: Check, **kw: Any) -> Case:
    return Case(name, "recipe", steps(empty, write(R, content)), RUN_EMPTY, 2, checks, **kw)


def bad_scene(name: str, old: str, new: str, key: str | None = None) -> Case:
    checks: tuple[Check, ...] = (says_at(S, key),) if key else (says(S),)
    return Case(name, "scene", steps(recipe, scene, edit(S, old, new)), RUN_SCENE, 2, checks)


def bad_station(name: str, text: Callable[[Ctx], str], expect: int = 2, **kw: Any) -> Case:
    setup = steps(recipe, stack, write("station.yaml", text))
    argv = ("run", R, "--station", "station.yaml", "--out", "out.json", "--quiet")
    default = says("modbus 127.0.0.1") if expect == 3 else says("station.yaml")
    checks: tuple[Check, ...] = kw.pop("checks", (default,))
    return Case(name, kw.pop("category", "station"), setup, argv, expect, checks, **kw)


def bad_stack(name: str, *setup: Setup, argv: tuple[str, ...] = CURVE, **kw: Any) -> Case:
    checks: tuple[Check, ...] = kw.pop("checks", (says("st"),))
    return Case(name, kw.pop("category", "stack"), steps(stack, *setup), argv, 2, checks, **kw)


def bad_image(name: str, *setup: Setup, argv: tuple[str, ...] = CURVE, **kw: Any) -> Case:
    kw.setdefault("checks", (says("0002"),))
    return bad_stack(name, *setup, argv=argv, category="image", **kw)


def flag(name: str, *argv: str, setup: Setup = stack, **kw: Any) -> Case:
    return Case(name, "flags", setup, tuple(argv), 2, **kw)


def out_case(name: str, setup: Setup, *argv: str, **kw: Any) -> Case:
    kw.setdefault("checks", (unchanged,))
    return Case(name, "outputs", setup, tuple(argv), kw.pop("expect", 2), **kw)


def stack_yaml(frames: str, header: str = "") -> str:
    return f"format: flexinspect-stack/1\npixel_size_mm: 0.05\n{header}frames: {frames}"


ONE_Z = stack_yaml("\n- {image: frames/0008.png, z_mm: 2.0, lights: {leds: [100, 100, 100]}}\n")
RUN_SIG = ("run", *RECIPES, "--simulate", S, "--out", "t.json")
STATION_RUN = ("run", R, "--station", "station.yaml", "--out", "out.json", "--quiet")
LATIN1 = SOIC.replace("gull-wing", "Möwenflügel").encode("latin-1")
DEEP = "family: soic-8\ndescription: " + "[" * 20000 + "]" * 20000 + "\n"

CASES: tuple[Case, ...] = (
    # ---------------------------------------------------------------- recipes
    bad_recipe("recipe-nan", "fine_step_mm: 0.2", "fine_step_mm: .nan", "fine_step_mm"),
    bad_recipe("recipe-inf", "max_area_mm2: 200", "max_area_mm2: .inf", "max_area_mm2"),
    bad_recipe("recipe-neg-inf", "max_offset_mm: 0.10", "max_offset_mm: -.inf", "max_offset"),
    bad_recipe(
        "recipe-pitch-1000x", PITCH, "pitch_mm: {min: 1220, nom: 1270, max: 1320}", "pitch_mm"
    ),
    bad_recipe(
        "recipe-leads-in-inches",
        f"{PITCH}\n    {WIDTH}\n    {LENGTH}",
        "pitch_mm: {min: 0.048, nom: 0.05, max: 0.052}\n"
        "    width_mm: {min: 0.012, nom: 0.016, max: 0.02}\n"
        "    length_mm: {min: 0.033, nom: 0.041, max: 0.049}",
        "pitch_mm",
    ),
    bad_recipe(
        "recipe-width-over-pitch", WIDTH, "width_mm: {min: 1.2, nom: 1.3, max: 1.4}", "nom: 1.3"
    ),
    bad_recipe(
        "recipe-min-over-max", PITCH, "pitch_mm: {min: 1.32, nom: 1.27, max: 1.22}", "pitch_mm"
    ),
    bad_recipe("recipe-count-per-side", "count: 8", "count: 7"),
    bad_recipe("recipe-duplicate-key", "count: 8", "count: 8\n    count: 8", "count: 8", nth=2),
    bad_recipe("recipe-unknown-key", "fine_step_mm: 0.2", "fine_step: 0.2", "fine_step:"),
    bad_recipe("recipe-wrong-type", "count: 8", "count: eight", "count: eight"),
    bad_recipe("recipe-bool-count", "count: 8", "count: yes", "count: yes"),
    bad_recipe("recipe-huge-int", "count: 8", "count: 99999999999999999999999"),
    bad_recipe(
        "recipe-light-fractions",
        "lights: {leds: [100, 100, 100]}",
        "lights: {leds: [1.0, 1.0, 1.0]}",
        "leds: [1.0",
    ),
    bad_recipe(
        "recipe-light-over-100",
        "lights: {backlight: 100}",
        "lights: {backlight: 150}",
        "backlight: 150",
    ),
    bad_recipe(
        "recipe-step-over-travel", "coarse_step_mm: 0.8", "coarse_step_mm: 50", "coarse_step"
    ),
    bad_recipe("recipe-tab-indent", "  length_mm: 6.00", "\tlength_mm: 6.00"),
    recipe_file("recipe-alias-bomb", SOIC + billion_laughs(), says(R)),
    recipe_file("recipe-5MB", SOIC + ("# " + "x" * 98 + "\n") * 52_000, says(R)),
    recipe_file("recipe-deep-nesting", DEEP, says(R)),
    recipe_file("recipe-binary", bytes(range(256)) * 64, says(R)),
    recipe_file("recipe-empty", b"", says(R)),
    recipe_file("recipe-list", "- soic-8\n- 8\n", says(R)),
    recipe_file("recipe-latin1", LATIN1, says(R)),
    Case("recipe-missing", "recipe", empty, RUN_EMPTY, 2, (says(R),)),
    Case("recipe-directory", "recipe", steps(empty, mkdir(R)), RUN_EMPTY, 2, (says(R),)),
    Case("recipe-fifo", "recipe", steps(empty, mkfifo(R)), RUN_EMPTY, 2, (says(R),)),
    Case(
        "recipe-dev-zero",
        "recipe",
        empty,
        ("run", "/dev/zero", "--simulate", E, "--out", "out.json", "--quiet"),
        2,
        (says("/dev/zero"),),
    ),
    Case(
        "recipe-indistinguishable",
        "recipe",
        steps(
            recipe,
            empty,
            copy("recipes/soic-8.yaml", "b.yaml"),
            edit("b.yaml", "family: soic-8", "family: soic-8b"),
        ),
        ("run", R, "b.yaml", "--simulate", E, "--out", "out.json", "--quiet"),
        2,
        (says("b.yaml"),),
    ),
    Case(
        "recipe-same-family-twice",
        "recipe",
        steps(recipe, empty, copy("recipes/soic-8.yaml", "b.yaml")),
        ("run", R, "b.yaml", "--simulate", E, "--out", "out.json", "--quiet"),
        2,
        (says("soic-8"),),
    ),
    Case(
        "recipe-check-nan",
        "recipe",
        steps(recipe, edit(R, "fine_step_mm: 0.2", "fine_step_mm: .nan")),
        ("recipe", "check", R),
        2,
        (says_at(R, "fine_step_mm"),),
    ),
    # ---------------------------------------------------------------- scenes
    bad_scene("scene-nan", "pixel_size_mm: 0.06", "pixel_size_mm: .nan", "pixel_size_mm"),
    bad_scene("scene-inf-position", "x_mm: 5.0", "x_mm: .inf", "x_mm: .inf"),
    bad_scene("scene-unknown-family", "family: soic-8", "family: qfp-44", "qfp-44"),
    bad_scene("scene-overlapping-parts", "x_mm: 5.0, y_mm: 2.6", "x_mm: -4.6, y_mm: 2.5"),
    bad_scene("scene-part-off-image", "x_mm: 5.0", "x_mm: 500.0", "x_mm: 500"),
    bad_scene("scene-huge-image", "image_size: [320, 240]", "image_size: [100000, 100000]"),
    bad_scene("scene-travel-inverted", "travel_mm: [-2.0, 8.0]", "travel_mm: [8.0, -2.0]"),
    bad_scene("scene-format", "format: flexinspect-scene/1", "format: flexinspect-scene/9"),
    Case(
        "scene-alias-bomb",
        "scene",
        steps(recipe, scene, append(S, billion_laughs())),
        RUN_SCENE,
        2,
        (says(S),),
    ),
    Case("scene-missing", "scene", recipe, RUN_SCENE, 2, (says(S),)),
    Case("scene-empty", "scene", steps(recipe, write(S, "")), RUN_SCENE, 2, (says(S),)),
    Case(
        "simulate-scene-nan",
        "scene",
        steps(scene, edit(S, "pixel_size_mm: 0.06", "pixel_size_mm: .nan")),
        ("simulate", S, "--out", "sim"),
        2,
        (says_at(S, "pixel_size_mm"), no_file("sim")),
    ),
    # ---------------------------------------------------------------- station files
    bad_station("station-nan-timeout", station_text(extra=", move_timeout_s: .nan")),
    bad_station("station-huge-timeout", station_text(extra=", move_timeout_s: 1.0e12")),
    bad_station("station-unknown-key", station_text(extra=", timeout: 1.0")),
    bad_station("station-port-70000", lambda ctx: station_text()(Ctx(ctx.dir, 70000))),
    bad_station(
        "station-retries-1000",
        lambda ctx: station_text()(ctx).replace("retries: 0", "retries: 1000"),
    ),
    bad_station("station-layers-4", station_text(extra=", n_layers: 4")),
    bad_station("station-travel-1e9", station_text(extra=", travel_mm: [0, 1.0e9]")),
    bad_station("station-no-camera", lambda ctx: station_text()(ctx).split("camera:")[0]),
    bad_station(
        "station-camera-missing-stack",
        station_text(camera="{replay: nowhere}"),
        checks=(says("nowhere"),),
    ),
    bad_station("station-two-cameras", station_text(camera="{replay: st, simulated: x.yaml}")),
    bad_station(
        "station-image-pixels-0",
        lambda ctx: station_text()(ctx) + "limits: {max_image_pixels: 0}\n",
    ),
    bad_station("station-alias-bomb", lambda ctx: station_text()(ctx) + billion_laughs()),
    # ---------------------------------------------------------------- Modbus devices
    bad_station(
        "modbus-closed-port",
        station_text(),
        3,
        device="closed",
        category="station/Modbus",
        checks=(says("127.0.0.1"), report("out.json", chips=0)),
    ),
    bad_station(
        "modbus-silent-device", station_text(), 3, device="silent", category="station/Modbus"
    ),
    bad_station("modbus-hangs-up", station_text(), 3, device="hangup", category="station/Modbus"),
    bad_station(
        "modbus-garbage-replies", station_text(), 3, device="garbage", category="station/Modbus"
    ),
    bad_station(
        "modbus-exception-everywhere",
        station_text(),
        3,
        device="exception",
        category="station/Modbus",
    ),
    bad_station(
        "modbus-wrong-transaction-id",
        station_text(),
        3,
        device="wrong-tid",
        category="station/Modbus",
    ),
    Case(
        "modbus-fault-on-first-move",
        "station/Modbus",
        steps(
            all_recipes,
            scene,
            write("station.yaml", station_text(camera=f"{{simulated: {S}}}")),
        ),
        ("run", *RECIPES, "--station", "station.yaml", "--out", "out.json", "--quiet"),
        3,
        (says("fault"),),
        device="serve",
        serve_args=("--fault-on-move", "1"),
    ),
    Case(
        "modbus-z-target-exception",
        "station/Modbus",
        steps(
            all_recipes,
            scene,
            write("station.yaml", station_text(camera=f"{{simulated: {S}}}")),
        ),
        ("run", *RECIPES, "--station", "station.yaml", "--out", "out.json", "--quiet"),
        3,
        (says("10"),),
        device="serve",
        serve_args=("--exception-register", "10"),
    ),
    # ---------------------------------------------------------------- stacks
    bad_stack("stack-yaml-missing", remove("st/stack.yaml")),
    bad_stack(
        "stack-bad-format-line",
        edit("st/stack.yaml", "format: flexinspect-stack/1", "format: flexinspect-stack/2"),
        checks=(says("st/stack.yaml:1:"),),
    ),
    bad_stack(
        "stack-frame-dotdot",
        copy("fixtures/stacks/two-heights/frames/0002.png", "outside.png"),
        edit("st/stack.yaml", "frames/0002.png", "../outside.png"),
    ),
    bad_stack(
        "stack-frame-absolute",
        copy("fixtures/stacks/two-heights/frames/0002.png", "outside.png"),
        edit("st/stack.yaml", "frames/0002.png", lambda ctx: str(ctx.dir / "outside.png")),
    ),
    bad_stack(
        "stack-frame-symlink-out",
        copy("fixtures/stacks/two-heights/frames/0002.png", "outside.png"),
        remove("st/frames/0002.png"),
        symlink("st/frames/0002.png", "../../outside.png"),
    ),
    bad_stack("stack-frame-missing", remove("st/frames/0002.png"), checks=(says("0002"),)),
    bad_stack("stack-frame-is-dir", edit("st/stack.yaml", "frames/0002.png", "frames")),
    bad_stack(
        "stack-frame-fifo",
        remove("st/frames/0002.png"),
        mkfifo("st/frames/0002.png"),
        checks=(says("0002"),),
    ),
    bad_stack(
        "stack-nan-z",
        edit("st/stack.yaml", "z_mm: 0.5\n", "z_mm: .nan\n"),
        checks=(says_at("st/stack.yaml", ".nan"),),
    ),
    bad_stack("stack-duplicate-frame", edit("st/stack.yaml", "z_mm: 0.75\n", "z_mm: 0.5\n")),
    bad_stack("stack-no-frames", write("st/stack.yaml", stack_yaml("[]\n"))),
    bad_stack(
        "stack-pixel-size-0", edit("st/stack.yaml", "pixel_size_mm: 0.05", "pixel_size_mm: 0")
    ),
    bad_stack("stack-unknown-key", edit("st/stack.yaml", "black_level:", "blacklevel:")),
    bad_stack(
        "stack-alias-bomb",
        append("st/stack.yaml", billion_laughs()),
    ),
    bad_stack("stack-one-z-focus", write("st/stack.yaml", ONE_Z), argv=("focus", "st")),
    bad_stack("stack-strict-focus", argv=("focus", "st", "--strict")),
    Case(
        "stack-is-a-file", "stack", write("st", "not a stack\n"), ("focus", "st"), 2, (says("st"),)
    ),
    # ---------------------------------------------------------------- images (frames)
    bad_image("image-png-bomb-100000", write("st/frames/0002.png", png_bomb(100_000, 100_000))),
    bad_image(
        "image-png-bomb-30000-run",
        recipe,
        write("st/frames/0017.png", png_bomb(30_000, 30_000)),
        edit("st/stack.yaml", "start_z_mm: 0.0", "start_z_mm: 2.0"),  # at the backlight frame
        argv=("run", R, "--replay", "st", "--out", "out.json", "--quiet"),
        checks=(says("0017"),),
    ),
    bad_image("image-truncated-png", frame(lambda b: b[: len(b) // 2])),
    bad_image("image-crc-error", frame(lambda b: b[:100] + bytes(40) + b[140:])),
    bad_image("image-empty-file", frame(lambda b: b"")),
    bad_image("image-gif", frame(lambda b: b"GIF89a" + bytes(200))),
    bad_image("image-text", frame(lambda b: b"this is not a picture\n" * 20)),
    bad_image(
        "image-corrupt-jpeg",
        cv2_frame(lambda img: img, "st/frames/0002.jpg"),
        frame(lambda b: b[:300] + bytes(30) + b[330:], "st/frames/0002.jpg"),
        edit("st/stack.yaml", "frames/0002.png", "frames/0002.jpg"),
    ),
    bad_image("image-mixed-depth", cv2_frame(lambda img: img.astype("uint16") * 257)),
    bad_image("image-mixed-size", cv2_frame(lambda img: img[:-1, :])),
    # Not refused: a colour frame is converted to grey (the stack format's contract).
    Case(
        "image-colour-frame-converted",
        "image",
        steps(stack, cv2_frame(lambda img: img[:, :, None].repeat(3, axis=2))),
        CURVE,
        0,
        lines=0,
        note="colour frames are read and converted to grayscale",
    ),
    bad_image(
        "image-float-tiff",
        cv2_frame(lambda img: img.astype("float32") / 255, "st/frames/0002.tif"),
        edit("st/stack.yaml", "frames/0002.png", "frames/0002.tif"),
    ),
    # ---------------------------------------------------------------- flags
    flag("flag-start-nan", "focus", "st", "--start", "nan", checks=(says("--start"),)),
    flag("flag-start-inf", "focus", "st", "--start", "inf", checks=(says("--start"),)),
    flag("flag-start-1e9", "focus", "st", "--start", "1e9", checks=(says("--start"),)),
    flag("flag-fine-step-nan", "focus", "st", "--fine-step", "nan", checks=(says("--fine"),)),
    flag("flag-coarse-step-0", "focus", "st", "--coarse-step", "0", checks=(says("--coarse"),)),
    flag("flag-max-acq-0", "focus", "st", "--max-acquisitions", "0", checks=(says("--max"),)),
    flag("flag-roi-3-numbers", "focus", "st", "--roi", "1,2,3", checks=(says("--roi"),)),
    flag("flag-roi-empty", "focus", "st", "--roi", "0,0,0,0", checks=(says("--roi"),)),
    flag("flag-roi-outside", "focus", "st", "--roi", "0,0,100000,100000", checks=(says("--roi"),)),
    flag("flag-roi-text", "curve", "st", "--roi", "a,b,c,d", checks=(says("--roi"),)),
    flag("flag-measure-bogus", "focus", "st", "--measure", "bogus", checks=(says("bogus"),)),
    flag("flag-curve-measure-bogus", "curve", "st", "--measure", "all", "--measure", "bogus"),
    flag("flag-search-bogus", "focus", "st", "--search", "bogus", checks=(says("bogus"),)),
    flag("flag-lights-bad-json", "focus", "st", "--lights", "{leds: [", checks=(says("--lights"),)),
    flag(
        "flag-lights-nan", "focus", "st", "--lights", '{"leds": [NaN]}', checks=(says("--lights"),)
    ),
    flag(
        "flag-lights-1e999",
        "curve",
        "st",
        "--lights",
        '{"leds": [1e999]}',
        checks=(says("--lights"),),
    ),
    flag(
        "flag-replay-twice",
        "run",
        R,
        "--replay",
        "st",
        "--replay",
        "st",
        "--out",
        "out.json",
        "--quiet",
        setup=steps(recipe, stack),
        checks=(says("--replay"), no_file("out.json")),
    ),
    flag(
        "flag-out-twice",
        "run",
        R,
        "--replay",
        "st",
        "--out",
        "a.json",
        "--out=b.json",
        "--quiet",
        setup=steps(recipe, stack),
        checks=(says("--out"), no_file("a.json"), no_file("b.json")),
    ),
    flag(
        "flag-two-sources",
        "run",
        R,
        "--replay",
        "st",
        "--simulate",
        E,
        "--out",
        "out.json",
        "--quiet",
        setup=steps(recipe, stack, empty),
    ),
    flag("flag-no-source", "run", R, "--out", "out.json", setup=recipe),
    flag(
        "flag-run-no-out",
        "run",
        R,
        "--simulate",
        E,
        setup=steps(recipe, empty),
        checks=(says("--out"),),
    ),
    flag("flag-out-no-value", "run", R, "--simulate", E, "--out", setup=steps(recipe, empty)),
    flag("flag-run-no-recipe", "run", "--simulate", E, "--out", "out.json", setup=empty),
    flag("flag-bogus-option", "--bogus", checks=(says("--bogus"),)),
    flag("flag-record-no-out", "record", R, "--simulate", E, setup=steps(recipe, empty)),
    flag(
        "flag-layers-0",
        "recipe",
        "check",
        R,
        "--layers",
        "0",
        setup=recipe,
        checks=(says("--layers"),),
    ),
    flag(
        "flag-check-travel-inverted",
        "recipe",
        "check",
        R,
        "--travel",
        "8,-2",
        setup=recipe,
        checks=(says("--travel"),),
    ),
    flag(
        "flag-check-pixel-size-nan",
        "recipe",
        "check",
        R,
        "--pixel-size",
        "nan",
        setup=recipe,
        checks=(says("--pixel-size"),),
    ),
    flag(
        "flag-simulate-z-nan",
        "simulate",
        S,
        "--out",
        "sim",
        "--z",
        "nan",
        setup=scene,
        checks=(says("--z"),),
    ),
    flag(
        "flag-simulate-z-step-0",
        "simulate",
        S,
        "--out",
        "sim",
        "--z",
        "0:1:0",
        setup=scene,
        checks=(says("--z"),),
    ),
    flag(
        "flag-simulate-z-million",
        "simulate",
        S,
        "--out",
        "sim",
        "--z",
        "0:1000:0.001",
        setup=scene,
        checks=(says("--z"), no_file("sim")),
    ),
    flag(
        "flag-simulate-states-bogus",
        "simulate",
        S,
        "--out",
        "sim",
        "--states",
        "bogus",
        setup=scene,
    ),
    flag(
        "flag-serve-speed-nan",
        "station",
        "serve",
        "station.yaml",
        "--speed",
        "nan",
        setup=steps(stack, write("station.yaml", station_text())),
        checks=(says("--speed"),),
        device="closed",  # a free port in the station file, should it serve
    ),
    # ---------------------------------------------------------------- outputs
    out_case(
        "out-is-recipe", steps(recipe, scene), "run", R, "--simulate", S, "--out", R, "--quiet"
    ),
    out_case(
        "out-is-scene", steps(recipe, scene), "run", R, "--simulate", S, "--out", S, "--quiet"
    ),
    out_case(
        "out-inside-stack",
        steps(recipe, stack),
        "run",
        R,
        "--replay",
        "st",
        "--out",
        "st/report.json",
        "--quiet",
        checks=(unchanged, no_file("st/report.json")),
    ),
    out_case(
        "out-is-station-stack",
        steps(recipe, stack, write("station.yaml", station_text())),
        "run",
        R,
        "--station",
        "station.yaml",
        "--out",
        "st/stack.yaml",
        "--quiet",
    ),
    out_case(
        "out-is-station-file",
        steps(recipe, stack, write("station.yaml", station_text())),
        "run",
        R,
        "--station",
        "station.yaml",
        "--out",
        "station.yaml",
        "--quiet",
    ),
    out_case(
        "record-report-own-stack",
        steps(recipe, scene),
        "record",
        R,
        "--simulate",
        S,
        "--out",
        "rec",
        "--report",
        "rec/stack.yaml",
        "--quiet",
        checks=(no_file("rec"),),
    ),
    out_case(
        "record-over-station-stack",
        steps(recipe, stack, write("station.yaml", station_text())),
        "record",
        R,
        "--station",
        "station.yaml",
        "--out",
        "st",
        "--overwrite",
        "--quiet",
    ),
    out_case(
        "record-over-scene",
        steps(recipe, scene),
        "record",
        R,
        "--simulate",
        S,
        "--out",
        S,
        "--overwrite",
        "--quiet",
    ),
    out_case(
        "out-symlink",
        steps(recipe, scene, symlink("r.json", R)),
        *RUN_SCENE[:4],
        "--out",
        "r.json",
        "--quiet",
    ),
    out_case(
        "out-hardlink",
        steps(recipe, scene, hardlink("r.json", R)),
        *RUN_SCENE[:4],
        "--out",
        "r.json",
        "--quiet",
    ),
    out_case(
        "out-fifo",
        steps(recipe, empty, mkfifo("f.json")),
        *RUN_EMPTY[:4],
        "--out",
        "f.json",
        "--quiet",
    ),
    out_case(
        "out-dev-stdout", steps(recipe, empty), *RUN_EMPTY[:4], "--out", "/dev/stdout", "--quiet"
    ),
    out_case("out-dev-null", steps(recipe, empty), *RUN_EMPTY[:4], "--out", "/dev/null", "--quiet"),
    out_case(
        "out-proc",
        steps(recipe, empty),
        *RUN_EMPTY[:4],
        "--out",
        "/proc/r.json",
        checks=(unchanged, says("/proc")),
    ),
    out_case(
        "out-directory",
        steps(recipe, empty, mkdir("d.json")),
        *RUN_EMPTY[:4],
        "--out",
        "d.json",
        "--quiet",
    ),
    # Not refused: the report's directory is created (as the README says), and the
    # empty scene finds no part (exit 1, nothing on stderr with --quiet).
    out_case(
        "out-no-such-dir",
        steps(recipe, empty),
        *RUN_EMPTY[:4],
        "--out",
        "nodir/r.json",
        "--quiet",
        expect=1,
        lines=0,
        checks=(),
    ),
    out_case(
        "out-is-images-dir",
        steps(recipe, empty),
        *RUN_EMPTY[:4],
        "--out",
        "img",
        "--images",
        "img",
        "--quiet",
    ),
    out_case(
        "images-into-stack",
        steps(recipe, stack),
        "run",
        R,
        "--replay",
        "st",
        "--out",
        "r.json",
        "--images",
        "st/frames",
        "--quiet",
    ),
    out_case(
        "images-picture-named-input",
        steps(scene, mkdir("img"), copy("recipes/soic-8.yaml", "img/chip-1-window.png")),
        "run",
        "img/chip-1-window.png",
        "--simulate",
        S,
        "--out",
        "r.json",
        "--images",
        "img",
        "--quiet",
    ),
    out_case(
        "images-is-file",
        steps(recipe, empty, write("f", "x")),
        *RUN_EMPTY[:4],
        "--out",
        "r.json",
        "--images",
        "f",
        "--quiet",
    ),
    out_case(
        "images-below-file",
        steps(recipe, empty, write("f", "x")),
        *RUN_EMPTY[:4],
        "--out",
        "r.json",
        "--images",
        "f/sub",
        "--quiet",
    ),
    out_case(
        "out-dash-stdout-json",
        steps(recipe, empty),
        *RUN_EMPTY[:4],
        "--out",
        "-",
        "--quiet",
        expect=1,
        lines=0,
        checks=(unchanged, stdout_json),
        note="not refused",
    ),
    # ---------------------------------------------------------------- signals
    Case(
        "signal-sigterm-run",
        "signals",
        steps(all_recipes, scene),
        RUN_SIG,
        143,
        (report("t.json", interrupted=True, error="interrupted by SIGTERM"),),
        progress=True,
        signal=signal.SIGTERM,
    ),
    Case(
        "signal-sighup-run",
        "signals",
        steps(all_recipes, scene),
        RUN_SIG,
        129,
        (report("t.json", interrupted=True, error="SIGHUP"),),
        progress=True,
        signal=signal.SIGHUP,
    ),
    Case(
        "signal-sigint-run",
        "signals",
        steps(all_recipes, scene),
        RUN_SIG,
        130,
        (report("t.json", interrupted=True),),
        progress=True,
        signal=signal.SIGINT,
    ),
    Case(
        "signal-sigterm-record",
        "signals",
        steps(all_recipes, scene),
        ("record", *RECIPES, "--simulate", S, "--out", "rec"),
        143,
        (report("rec/report.json", interrupted=True, error="SIGTERM"),),
        progress=True,
        signal=signal.SIGTERM,
    ),
)


#: Cases left out of the default run (which should take about two minutes on two idle
#: cores): variations of a default case; ``--all`` or ``--only`` runs them too.
#: ``out-no-such-dir``: ``--out nodir/r.json`` creates the report's directory (decided:
#: like ``mkdir -p``; the writability probe still refuses a place that cannot be made).
EXTENDED = frozenset(
    {
        "recipe-neg-inf",
        "recipe-huge-int",
        "recipe-light-over-100",
        "recipe-list",
        "recipe-check-nan",
        "recipe-count-per-side",
        "scene-empty",
        "stack-unknown-key",
        "stack-frame-is-dir",
        "image-text",
        "flag-start-inf",
        "flag-start-1e9",
        "flag-fine-step-nan",
        "flag-roi-empty",
        "flag-roi-text",
        "flag-curve-measure-bogus",
        "flag-lights-1e999",
        "flag-run-no-recipe",
        "flag-record-no-out",
        "flag-simulate-z-step-0",
        "flag-simulate-states-bogus",
        "out-dev-null",
        "out-directory",
        "record-over-scene",
        "out-is-station-file",
        "signal-sigint-run",
        "recipe-min-over-max",
        "recipe-wrong-type",
        "recipe-directory",
        "scene-inf-position",
        "scene-part-off-image",
        "scene-format",
        "scene-missing",
        "station-port-70000",
        "station-travel-1e9",
        "station-two-cameras",
        "station-layers-4",
        "stack-pixel-size-0",
        "stack-is-a-file",
        "stack-no-frames",
        "image-empty-file",
        "flag-coarse-step-0",
        "flag-search-bogus",
        "flag-roi-outside",
        "flag-two-sources",
        "flag-no-source",
        "flag-out-no-value",
        "flag-simulate-z-nan",
        "images-is-file",
        "out-is-images-dir",
        "out-no-such-dir",
        "flag-check-pixel-size-nan",
    }
)
assert {c.name for c in CASES} >= EXTENDED


# --------------------------------------------------------------------------- devices


class MiniDevice:
    """A misbehaving Modbus TCP device on loopback, in a thread of the benchmark:
    ``silent`` never answers, ``hangup`` closes every connection at once, ``garbage``
    answers noise, ``exception`` answers every request with exception code 2 (illegal
    data address), ``wrong-tid`` answers with another transaction id."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.listen(8)
        self.sock.settimeout(0.1)
        self.port = int(self.sock.getsockname()[1])
        self.stop = threading.Event()
        self.conns: list[socket.socket] = []
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except (TimeoutError, OSError):
                continue
            if self.kind == "hangup":
                conn.close()
                continue
            self.conns.append(conn)
            threading.Thread(target=self._talk, args=(conn,), daemon=True).start()

    def _talk(self, conn: socket.socket) -> None:
        conn.settimeout(0.1)
        buf = b""
        while not self.stop.is_set():
            try:
                chunk = conn.recv(4096)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while len(buf) >= 8:
                tid, _, length, unit = struct.unpack(">HHHB", buf[:7])
                if len(buf) < 6 + length:
                    break
                fc, buf = buf[7], buf[6 + length :]
                if self.kind == "garbage":
                    reply = os.urandom(9)
                elif self.kind in ("exception", "wrong-tid"):
                    t = tid if self.kind == "exception" else tid ^ 0x5A5A
                    reply = struct.pack(">HHHBBB", t, 0, 3, unit, fc | 0x80, 2)
                else:
                    continue  # silent
                with contextlib.suppress(OSError):
                    conn.sendall(reply)

    def close(self) -> None:
        self.stop.set()
        self.sock.close()
        for c in self.conns:
            with contextlib.suppress(OSError):
                c.close()
        self.thread.join(1.0)


def cli() -> list[str]:
    """How to start flexinspect: the interpreter running this, ``-P`` so that a case's
    files cannot shadow a module."""
    return [sys.executable, "-P", "-m", "flexinspect"]


@contextlib.contextmanager
def device(case: Case, ctx_dir: Path) -> Iterator[int]:
    """The case's Modbus device, if any; yields its port (a closed one for ``closed``)."""
    if case.device is None:
        yield 1
    elif case.device in ("closed", "serve"):
        yield free_port()
    else:
        dev = MiniDevice(case.device)
        try:
            yield dev.port
        finally:
            dev.close()


@contextlib.contextmanager
def serve(case: Case, ctx: Ctx, log: Path) -> Iterator[None]:
    """``flexinspect station serve`` for a ``serve`` case, until the port answers."""
    if case.device != "serve":
        yield
        return
    argv = [*cli(), "station", "serve", "station.yaml", "--port", str(ctx.port)]
    with log.open("wb") as out:
        proc = subprocess.Popen(
            [*argv, *case.serve_args], cwd=ctx.dir, stdout=out, stderr=out, stdin=subprocess.DEVNULL
        )
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and proc.poll() is None:
            with (
                contextlib.suppress(OSError),
                socket.create_connection(("127.0.0.1", ctx.port), 0.2),
            ):
                break
            time.sleep(0.05)
        yield
    finally:
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


# --------------------------------------------------------------------------- running


@dataclass
class Result:
    name: str
    category: str
    expect: int
    code: int | None
    lines: int  # error lines on stderr (progress lines not counted where allowed)
    progress_lines: int
    time_s: float  # wall time (for a signal case: from the signal to the exit)
    total_s: float
    peak_mb: float
    killed: str  # "hang" (killed at the timeout), ">2000MB" (killed for memory) or ""
    failed_checks: list[str] = field(default_factory=list)
    stderr: list[str] = field(default_factory=list)
    expect_lines: int = 1
    setup_error: str | None = None

    @property
    def right_code(self) -> bool:
        return self.code == self.expect

    @property
    def right_answer(self) -> bool:
        """Exit status, stderr lines and extra checks right (time and memory aside)."""
        return (
            self.setup_error is None
            and not self.killed
            and self.right_code
            and self.lines == self.expect_lines
            and not self.failed_checks
        )

    @property
    def ok(self) -> bool:
        return self.right_answer and self.time_s < GOAL_S and self.peak_mb < GOAL_MB


def run_case(case: Case, timeout: float = 10.0) -> Result:
    """Run one case in a fresh temporary directory and measure it."""
    with tempfile.TemporaryDirectory(prefix=f"hostile-{case.name}-") as tmp:
        base = Path(tmp)
        d = base / "case"
        d.mkdir()
        with device(case, d) as port:
            ctx = Ctx(d, port)
            try:
                case.setup(ctx)
            except Exception as exc:  # a case that cannot be built is reported, not raised
                return Result(
                    case.name,
                    case.category,
                    case.expect,
                    None,
                    0,
                    0,
                    0.0,
                    0.0,
                    0.0,
                    "",
                    setup_error=f"{type(exc).__name__}: {exc}",
                )
            before = snapshot(d)
            with serve(case, ctx, base / "serve.log"):
                code, times, peak, killed = _spawn(case, d, base, timeout)
            out = (base / "stdout").read_bytes()
            err = (base / "stderr").read_text(encoding="utf-8", errors="replace")
            outcome = Outcome(d, before, code, out, err)
            checks = ((unchanged,) if case.inputs_unchanged else ()) + case.checks
            failed = []
            for check in dict.fromkeys(checks):  # each check once
                try:
                    problem = check(outcome)
                except Exception as exc:
                    problem = f"check raised {type(exc).__name__}: {exc}"
                if problem:
                    failed.append(problem)
    lines = err.splitlines()
    progress = [ln for ln in lines if case.progress and PROGRESS.match(ln)]
    return Result(
        case.name,
        case.category,
        case.expect,
        code,
        len(lines) - len(progress),
        len(progress),
        times[0],
        times[1],
        peak,
        killed,
        failed,
        [ln for ln in lines if ln not in progress],
        case.lines,
    )


def _spawn(
    case: Case, d: Path, base: Path, timeout: float
) -> tuple[int | None, tuple[float, float], float, str]:
    """Start the command, send the case's signal once it runs, reap it with ``os.wait4``."""
    env = dict(os.environ, PYTHONDONTWRITEBYTECODE="1", PYTHONUNBUFFERED="1")
    with (base / "stdout").open("wb") as out, (base / "stderr").open("wb") as err:
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [*cli(), *case.argv],
            cwd=d,
            stdin=subprocess.DEVNULL,
            stdout=out,
            stderr=err,
            env=env,
            start_new_session=True,
        )
    t_signal: float | None = None
    killed = ""
    peak = 0.0
    while True:
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid:
            break
        peak = max(peak, _hwm_mb(proc.pid))
        now = time.perf_counter()
        if case.signal is not None and t_signal is None:
            text = (base / "stderr").read_bytes()
            if b"segmented" in text or b"chip " in text or now - t0 > timeout / 2:
                os.kill(proc.pid, case.signal)
                t_signal = now
        if not killed and (now - t0 > timeout or _rss_mb(proc.pid) > KILL_MB):
            killed = "hang" if now - t0 > timeout else f">{KILL_MB:.0f}MB"
            os.killpg(proc.pid, signal.SIGKILL)
        time.sleep(0.003)
    t1 = time.perf_counter()
    code = os.waitstatus_to_exitcode(status)
    proc.returncode = code  # reaped here: keep Popen from waiting again
    total = t1 - t0
    elapsed = t1 - t_signal if t_signal is not None else total
    # ru_maxrss keeps the parent's peak across fork and exec (Linux records the old
    # memory's high-water mark at exec): the child's own peak is the VmHWM of the exec'd
    # program, sampled while it runs; ru_maxrss only when it ended before a sample.
    mb = peak if peak > 0 else usage.ru_maxrss / 1024.0
    return (None if killed else code), (elapsed, total), mb, killed


def _hwm_mb(pid: int) -> float:
    """The peak resident memory (VmHWM) of a running process's program (0 once gone)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return 0.0


def _rss_mb(pid: int) -> float:
    """The resident memory of a running process (0 once it is gone)."""
    try:
        with open(f"/proc/{pid}/statm", encoding="ascii") as f:
            return int(f.read().split()[1]) * PAGE / 2**20
    except (OSError, ValueError, IndexError):
        return 0.0


# --------------------------------------------------------------------------- printing


def shorten(text: str, n: int) -> str:
    return text if len(text) <= n else text[: n - 3] + "..."


def print_table(results: list[Result]) -> None:
    head = (
        f"{'case':34} {'category':14} {'exp':>3} {'got':>4} {'lines':>5} {'time s':>6} "
        f"{'MB':>5}  ok    first stderr line"
    )
    print(head)
    print("-" * len(head))
    for r in results:
        got = r.killed[:4] if r.killed else ("-" if r.code is None else str(r.code))
        lines = str(r.lines) + (f"+{r.progress_lines}p" if r.progress_lines else "")
        first = r.setup_error or (r.stderr[0] if r.stderr else "(nothing on stderr)")
        flag = "OK" if r.ok else "FAIL"
        print(
            f"{r.name:34} {r.category:14} {r.expect:>3} {got:>4} {lines:>5} {r.time_s:6.2f} "
            f"{r.peak_mb:5.0f}  {flag:5} {shorten(first, 110)}"
        )
        for problem in r.failed_checks:
            print(f"{'':34} {'':14} check: {shorten(problem, 120)}")


def summary(results: list[Result]) -> dict[str, Any]:
    n = len(results)
    ran = [r for r in results if r.setup_error is None]
    data: dict[str, Any] = {
        "cases": n,
        "meet_goal": sum(r.ok for r in results),
        "right_answer": sum(r.right_answer for r in results),
        "right_exit_code": sum(r.right_code for r in results),
        "right_stderr_lines": sum(r.lines == r.expect_lines for r in ran),
        "under_2s": sum(r.time_s < GOAL_S for r in ran),
        "under_300MB": sum(r.peak_mb < GOAL_MB for r in ran),
        "checks_pass": sum(not r.failed_checks for r in ran),
        "killed": sum(bool(r.killed) for r in results),
        "setup_errors": n - len(ran),
        "median_time_s": statistics.median([r.time_s for r in ran]) if ran else 0.0,
        "median_peak_MB": statistics.median([r.peak_mb for r in ran]) if ran else 0.0,
        "max_time_s": max((r.time_s for r in ran), default=0.0),
        "max_peak_MB": max((r.peak_mb for r in ran), default=0.0),
        "by_category": {
            c: f"{sum(r.ok for r in results if r.category == c)}/"
            f"{sum(r.category == c for r in results)}"
            for c in CATEGORIES
        },
    }
    return data


def print_summary(s: dict[str, Any]) -> None:
    n = s["cases"]
    print(
        f"\n{n} cases: {s['meet_goal']} meet the goal "
        f"({100 * s['meet_goal'] / max(n, 1):.0f} %: exit status, one stderr line, "
        f"< {GOAL_S:g} s, < {GOAL_MB:g} MB, extra checks)"
    )
    print(
        f"  right exit status {s['right_exit_code']}, right stderr line count "
        f"{s['right_stderr_lines']}, under {GOAL_S:g} s {s['under_2s']}, under {GOAL_MB:g} MB "
        f"{s['under_300MB']}, extra checks pass {s['checks_pass']}"
    )
    print(
        f"  right answer, time and memory aside: {s['right_answer']}; killed (hang or memory) "
        f"{s['killed']}, setup errors {s['setup_errors']}"
    )
    print(
        f"  median {s['median_time_s']:.2f} s, {s['median_peak_MB']:.0f} MB; "
        f"max {s['max_time_s']:.2f} s, {s['max_peak_MB']:.0f} MB"
    )
    print(
        "  by category (meet the goal / cases): "
        + ", ".join(f"{c} {v}" for c, v in s["by_category"].items())
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--only",
        action="append",
        default=[],
        help="Run the cases whose name or category contains SUBSTR (repeatable).",
    )
    ap.add_argument("--json", type=Path, help="Write the results as JSON.")
    ap.add_argument("--check", action="store_true", help="Exit 1 when a case misses the goal.")
    ap.add_argument(
        "--jobs", type=int, default=1, help="Cases run at once (default 1: clean timings)."
    )
    ap.add_argument("--timeout", type=float, default=10.0, help="Seconds before a case is killed.")
    ap.add_argument("--list", action="store_true", help="List the cases and exit.")
    ap.add_argument(
        "--all", action="store_true", help=f"Also the {len(EXTENDED)} cases of the long table."
    )
    args = ap.parse_args(argv)
    cases = [
        c
        for c in CASES
        if (args.all or args.only or c.name not in EXTENDED)
        and (not args.only or any(s in c.name or s in c.category for s in args.only))
    ]
    if args.list:
        for c in cases:
            print(f"{c.name:34} {c.category:14} {c.expect:>3}  flexinspect {' '.join(c.argv)}")
        return 0
    t = time.perf_counter()
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        results = list(pool.map(lambda c: run_case(c, args.timeout), cases))
    print_table(results)
    s = summary(results)
    print_summary(s)
    print(
        f"  ({len(cases)} cases in {time.perf_counter() - t:.0f} s, {args.jobs} at a time, "
        f"python {sys.version.split()[0]}, load average {os.getloadavg()[0]:.1f})"
    )
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "summary": s,
                    "results": [
                        asdict(r) | {"ok": r.ok, "right_answer": r.right_answer} for r in results
                    ],
                },
                indent=2,
            ),
            encoding="utf-8",
        )
    return 1 if args.check and s["meet_goal"] < len(results) else 0


if __name__ == "__main__":
    sys.exit(main())
