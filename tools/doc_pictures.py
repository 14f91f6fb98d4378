"""Make the pictures of the documentation: ``docs/overlay-*.png``.

Runs the three shipped recipes on two simulated scenes with ``--images`` and copies:

- ``docs/overlay-soic-8.png``: the overlay of the SOIC-8 of the paper's scene
  (``fixtures/scenes/paper-fig11.yaml``, what ``make demo`` inspects), a pass;
- ``docs/overlay-soic-8-missing.png``: the SOIC-8 of ``inspect-defects.yaml`` whose lead
  3 is missing, a fail (the missing lead dashed at its nominal place);
- ``docs/overlay-field.png``: the ``field.png`` of ``inspect-defects.yaml``.

The PNGs are written with the strongest compression, so that they stay small in the
repository. Usage: ``python tools/doc_pictures.py [--out DIR]`` (default ``docs``).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import cv2

from flexinspect.errors import FlexinspectError
from flexinspect.job import run_job
from flexinspect.report import ChipReport, Source
from flexinspect.station.open import open_simulated

ROOT = Path(__file__).resolve().parent.parent
RECIPES: list[str | Path] = sorted((ROOT / "recipes").glob("*.yaml"))
SCENES = ROOT / "fixtures" / "scenes"


def _images(scene: str, where: Path) -> tuple[Path, list[ChipReport]]:
    """Run ``scene`` with --images into ``where``; the images directory and the chips."""
    path = SCENES / scene
    result = run_job(
        RECIPES,
        lambda: open_simulated(path),
        Source(kind="simulate", path=str(path)),
        where / "report.json",
        images=where / "images",
    )
    return where / "images", result.report.chips


def _copy(src: Path, dst: Path) -> None:
    picture = cv2.imread(str(src))
    if picture is None or not cv2.imwrite(str(dst), picture, [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise SystemExit(f"doc_pictures: error: cannot copy {src} to {dst}")
    print(f"{dst} ({dst.stat().st_size // 1024} KiB)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(ROOT / "docs"), help="output directory")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            paper, chips = _images("paper-fig11.yaml", Path(tmp) / "paper")
            soic = next(c for c in chips if c.family == "soic-8")
            _copy(paper / f"chip-{soic.id}-overlay.png", out / "overlay-soic-8.png")
            defects, chips = _images("inspect-defects.yaml", Path(tmp) / "defects")
            missing = next(c for c in chips if c.leads is not None and c.leads.missing)
            _copy(defects / f"chip-{missing.id}-overlay.png", out / "overlay-soic-8-missing.png")
            _copy(defects / "field.png", out / "overlay-field.png")
        except FlexinspectError as exc:
            print(f"doc_pictures: error: {exc}", file=sys.stderr)
            return exc.exit_code
    return 0


if __name__ == "__main__":
    sys.exit(main())
