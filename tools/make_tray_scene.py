"""Generate the tray scenes of ``fixtures/scenes/``: trays of mixed parts, and the
shallow depth-of-field scene of issue 9.

How the trays are made: ``rows x cols`` cells over a 2448 x 2048 px field at 0.03 mm per
pixel (73.4 x 61.4 mm, the shipped recipes' pixel size); one part per cell, its family
drawn (seeded) from the families that have a shipped recipe (``soic-8``, ``chip-1206``,
``alcap-6.3``), turned by one of the four quarter turns plus up to +-3 degrees, at the
height the part library gives (no seat offset). The parts of the outer cells are pushed
to the field's edges: the rectangle holding the part and its leads ends 0.4 to 1.0 mm
(13 to 33 px, seeded) from the image border, so a row and a column of parts lie where
the ring light falls off, and the four corner parts in the corners; inner parts sit at
their cell's centre with a small seeded offset. The station is that of the other fixture
scenes (three LED layers, backlight, projector, 8-bit sensor with noise).

``shallow-dof.yaml`` is the issue's station with a shallow depth of field: an aperture of
108 mm at 150 mm (blur circle 0.72 mm per mm of defocus: sigma 0.27 mm at 1.5 mm), the
stage starting 1.5 mm below the stage surface, four good SOIC-8, a 1206 chip and a
capacitor on a 1224 x 1024 px field.

Run it (``python tools/make_tray_scene.py``) to rewrite the three committed files;
``--rows R --cols C --seed S --out FILE`` writes another tray. The test suite checks that
the committed files are what this script makes (``tests/test_tray_scenes.py``).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from flexinspect.sim.scene import PartPlacement, Scene, footprint_corners, parse_scene

ROOT = Path(__file__).resolve().parent.parent
SCENES = ROOT / "fixtures" / "scenes"

FAMILIES = ("soic-8", "chip-1206", "alcap-6.3")
FIELD_PX = (2448, 2048)
PIXEL_SIZE_MM = 0.03
EDGE_MARGIN_MM = (0.4, 1.0)  # envelope to image border, for the parts of outer cells
MAX_TILT_DEG = 3.0
INNER_JITTER = 0.15  # of the free room in a cell

_STATION = """\
camera:
  image_size: [{cols}, {rows}]
  pixel_size_mm: {pixel}
  working_distance_mm: 150.0
  aperture_mm: {aperture}{aperture_note}
  blur_floor_px: 0.6
sensor: {{gain: 1.0, black_level: 2, read_noise: 1.0, shot_noise: 0.05, bit_depth: 8, seed: {seed}}}
stage: {{travel_mm: [{travel_lo}, {travel_hi}], start_z_mm: {start}}}
illumination:
  layers:
    - {{radius_mm: 20, height_mm: 150, leds: 12}}
    - {{radius_mm: 50, height_mm: 60, leds: 16}}
    - {{radius_mm: 60, height_mm: 20, leds: 24}}
parts:
"""


@dataclass(frozen=True)
class Placement:
    """One generated part: id, family and pose (stage mm, degrees counter-clockwise)."""

    id: str
    family: str
    x_mm: float
    y_mm: float
    rotation_deg: float

    def line(self) -> str:
        return (
            f"  - {{id: {self.id}, family: {self.family}, x_mm: {self.x_mm:.3f}, "
            f"y_mm: {self.y_mm:.3f}, rotation_deg: {self.rotation_deg:.2f}}}"
        )


def _half_extents(family: str, rotation_deg: float) -> tuple[float, float]:
    """Half extents (x, y) in mm of the axis-aligned box of a part's envelope."""
    lib = Scene().library()
    corners = footprint_corners(
        lib.families[family], PartPlacement(family=family, rotation_deg=rotation_deg)
    )
    xs = [c[0] for c in corners]
    ys = [c[1] for c in corners]
    return 0.5 * (max(xs) - min(xs)), 0.5 * (max(ys) - min(ys))


def tray_placements(
    rows: int,
    cols: int,
    seed: int,
    *,
    field_px: tuple[int, int] = FIELD_PX,
    pixel_size_mm: float = PIXEL_SIZE_MM,
    families: tuple[str, ...] = FAMILIES,
) -> list[Placement]:
    """The parts of a ``rows x cols`` tray, seeded (see the module docstring).

    Every family appears at least once when there are as many cells as families; the
    parts of the first and last row and column end 0.4 to 1.0 mm from the border.
    """
    if rows < 2 or cols < 2:
        raise ValueError(f"a tray has at least 2 x 2 cells (got {rows} x {cols})")
    rng = np.random.default_rng(seed)
    n = rows * cols
    fams = [families[k % len(families)] for k in range(n)]
    rng.shuffle(fams)
    width, height = field_px[0] * pixel_size_mm, field_px[1] * pixel_size_mm
    x0, y1 = -width / 2, height / 2  # left, top (rows of the tray run top to bottom)
    cw, ch = width / cols, height / rows
    out: list[Placement] = []
    for r in range(rows):
        for c in range(cols):
            k = r * cols + c
            family = fams[k]
            quarter = int(rng.integers(0, 4))
            tilt = float(rng.uniform(-MAX_TILT_DEG, MAX_TILT_DEG))
            rot = 90.0 * quarter + tilt
            hx, hy = _half_extents(family, rot)
            if hx > cw / 2 or hy > ch / 2:
                raise ValueError(f"a {family} does not fit a cell of {cw:.2f} x {ch:.2f} mm")
            jx, jy = rng.uniform(-1.0, 1.0, size=2)
            mx, my = rng.uniform(*EDGE_MARGIN_MM, size=2)
            x = x0 + (c + 0.5) * cw + INNER_JITTER * jx * (cw / 2 - hx)
            y = y1 - (r + 0.5) * ch + INNER_JITTER * jy * (ch / 2 - hy)
            if c == 0:
                x = x0 + mx + hx
            elif c == cols - 1:
                x = -x0 - mx - hx
            if r == 0:
                y = y1 - my - hy
            elif r == rows - 1:
                y = -y1 + my + hy
            out.append(Placement(f"p{k + 1:02d}", family, float(x), float(y), float(rot)))
    return out


def tray_yaml(rows: int, cols: int, seed: int, name: str) -> str:
    """The scene file of a tray (text, checked by the scene loader)."""
    parts = tray_placements(rows, cols, seed)
    counts = {f: sum(1 for p in parts if p.family == f) for f in FAMILIES}
    head = [
        f"# A generated tray of {rows * cols} defect-free parts on a {rows} x {cols} grid "
        f"({', '.join(f'{v} {k}' for k, v in counts.items())}),",
        "# the outer ones at the field's edges and corners, where the ring light falls off.",
        f"# Made by tools/make_tray_scene.py (seed {seed}); do not edit, rerun it.",
        "format: flexinspect-scene/1",
        f"name: {name}",
    ]
    station = _STATION.format(
        cols=FIELD_PX[0],
        rows=FIELD_PX[1],
        pixel=PIXEL_SIZE_MM,
        aperture=18.0,
        aperture_note="",
        seed=seed,
        travel_lo=-2.0,
        travel_hi=8.0,
        start=0.0,
    )
    text = "\n".join(head) + "\n" + station + "\n".join(p.line() for p in parts) + "\n"
    parse_scene(text, f"{name}.yaml")
    return text


# The shallow depth-of-field station: sigma = blur_per_mm * dz / 4 = 0.27 mm at 1.5 mm.
SHALLOW_SIGMA_MM, SHALLOW_DEFOCUS_MM = 0.27, 1.5
SHALLOW_APERTURE_MM = 150.0 * 4 * SHALLOW_SIGMA_MM / SHALLOW_DEFOCUS_MM  # 108 mm


def shallow_dof_yaml() -> str:
    """The issue's shallow depth-of-field scene (text, checked by the scene loader)."""
    parts = [
        Placement("soic-a", "soic-8", -12.0, 7.5, 2.0),
        Placement("soic-b", "soic-8", -3.0, 7.5, 91.0),
        Placement("soic-c", "soic-8", -12.0, -7.0, 178.5),
        Placement("soic-d", "soic-8", -3.0, -7.0, -2.5),
        Placement("chip", "chip-1206", 6.5, 8.0, 1.5),
        Placement("capacitor", "alcap-6.3", 10.5, -5.0, -3.0),
    ]
    head = [
        "# The station of issue 9 with a shallow depth of field: an aperture of "
        f"{SHALLOW_APERTURE_MM:g} mm at 150 mm,",
        "# a blur circle of 0.72 mm per mm of defocus (sigma 0.27 mm at 1.5 mm); the stage "
        "starts 1.5 mm",
        "# below the parts. Four good SOIC-8, a 1206 chip and a capacitor.",
        "# Made by tools/make_tray_scene.py; do not edit, rerun it.",
        "format: flexinspect-scene/1",
        "name: shallow-dof",
    ]
    station = _STATION.format(
        cols=1224,
        rows=1024,
        pixel=PIXEL_SIZE_MM,
        aperture=f"{SHALLOW_APERTURE_MM:.1f}",
        aperture_note="   # blur sigma 0.27 mm at 1.5 mm of defocus",
        seed=27,
        travel_lo=-3.0,
        travel_hi=8.0,
        start=-1.5,
    )
    text = "\n".join(head) + "\n" + station + "\n".join(p.line() for p in parts) + "\n"
    scene, _ = parse_scene(text, "shallow-dof.yaml")
    sigma = scene.camera.blur_per_mm_value * SHALLOW_DEFOCUS_MM / 4
    assert math.isclose(sigma, SHALLOW_SIGMA_MM, rel_tol=1e-9), sigma
    return text


# A small station similar to the tray's: the field, the rings and the lens scaled by
# EDGE_SCALE about the optical axis (the LEDs' power by its square, so each irradiance
# and every angle at a field point is the tray's at the point EDGE_SCALE times closer to
# the axis), the parts kept at their size. Its corners see the light of the tray's.
EDGE_FIELD_PX = (480, 400)
EDGE_SCALE = 0.2
_EDGE_TRAY_LAYERS = ((20.0, 150.0, 12), (50.0, 60.0, 16), (60.0, 20.0, 24))


def edge_yaml(
    parts: list[tuple[str, str, float]], *, missing: dict[str, int] | None = None, seed: int = 3
) -> str:
    """A small scene of the scaled station with parts pushed into its corners.

    ``parts``: (id, family, rotation_deg) for the corners top-left, top-right,
    bottom-left, bottom-right (in that order, up to four); each lies 0.5 mm from both
    borders. ``missing``: part id -> the lead (pin) that part lacks.
    """
    k = EDGE_SCALE
    width, height = EDGE_FIELD_PX[0] * PIXEL_SIZE_MM, EDGE_FIELD_PX[1] * PIXEL_SIZE_MM
    layers = "\n".join(
        f"    - {{radius_mm: {r * k:g}, height_mm: {h * k:g}, leds: {n}, power: {0.007 * k * k:g}}}"
        for r, h, n in _EDGE_TRAY_LAYERS
    )
    lines = [
        "format: flexinspect-scene/1",
        "name: edge",
        "camera:",
        f"  image_size: [{EDGE_FIELD_PX[0]}, {EDGE_FIELD_PX[1]}]",
        f"  pixel_size_mm: {PIXEL_SIZE_MM}",
        f"  working_distance_mm: {150.0 * k:g}",
        f"  aperture_mm: {18.0 * k:g}",
        "  blur_per_mm: 0.12",
        "  blur_floor_px: 0.6",
        "sensor: {gain: 1.0, black_level: 2, read_noise: 1.0, shot_noise: 0.05, "
        f"bit_depth: 8, seed: {seed}}}",
        "stage: {travel_mm: [-2.0, 4.0], start_z_mm: 0.0}",
        "illumination:",
        "  layers:",
        layers,
        "parts:",
    ]
    corners = ((-1, 1), (1, 1), (-1, -1), (1, -1))
    for (pid, family, rot), (sx, sy) in zip(parts, corners, strict=False):
        hx, hy = _half_extents(family, rot)
        x = sx * (width / 2 - 0.5 - hx)
        y = sy * (height / 2 - 0.5 - hy)
        line = Placement(pid, family, x, y, rot).line()
        if missing and pid in missing:
            line = line[:-1] + f", defects: [{{kind: missing_lead, lead: {missing[pid]}}}]}}"
        lines.append(line)
    text = "\n".join(lines) + "\n"
    parse_scene(text, "edge.yaml")
    return text


def committed() -> dict[str, str]:
    """The committed scene files: name -> text."""
    return {
        "tray-16.yaml": tray_yaml(4, 4, 16, "tray-16"),
        "tray-36.yaml": tray_yaml(6, 6, 36, "tray-36"),
        "shallow-dof.yaml": shallow_dof_yaml(),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, help="rows of a custom tray")
    ap.add_argument("--cols", type=int, help="columns of a custom tray")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="where the custom tray goes")
    args = ap.parse_args(argv)
    if args.rows or args.cols or args.out:
        if not (args.rows and args.cols and args.out):
            ap.error("a custom tray needs --rows, --cols and --out")
        args.out.write_text(tray_yaml(args.rows, args.cols, args.seed, args.out.stem))
        print(f"wrote {args.out}")
        return 0
    for name, text in committed().items():
        path = SCENES / name
        path.write_text(text)
        print(f"wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
