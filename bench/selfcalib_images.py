"""Benchmark: self-calibration from real images, ici against COLMAP, on the Strecha sets (issue 23, item 4).

    .venv/bin/python bench/selfcalib_images.py [--out bench/selfcalib_images.md] [--sets fountain_p11 castle_p30]

Data (``--shared``, default ../shared/data): ``fountain_p11`` (11 views at 3072x2048, downscaled 4x
here with cv2.INTER_AREA) and ``castle_p30`` (30 views, stored downscaled to 768x512). Truth: the
benchmark's K (the same for every view), scaled to 768x512 with ``Intrinsics.scaled(0.25)``: focal
lengths / 4, principal point (c + 0.5) / 4 - 0.5 (pixel centres at integer coordinates).

Methods, all on the same 768x512 BGR arrays in file order, in one run on this machine:

* ici: ``ici_selfcalib.images.calibrate_from_images`` with default options (SIFT, all pairs, F per
  pair, Kruppa, bundle adjustment). Timed over the whole call; a refusal (the project's IciError,
  a ValueError) is recorded with its message and the time until it was raised.
* COLMAP (pycolmap 4.2.1), one shared camera (CameraMode.SINGLE) of model PINHOLE or SIMPLE_RADIAL:
  ``extract_features`` (SIFT, default options), ``match_exhaustive``, ``incremental_mapping`` (default
  options); the camera of the reconstruction with the most registered images. The images are written
  losslessly (PNG) to a temporary folder first, untimed; the time covers extraction, matching and
  mapping. COLMAP puts the centre of the top-left pixel at (0.5, 0.5): its principal point is
  converted with -0.5 to compare with the truth.

Reported per set and method: fx, fy, u0, v0 (ici: +- its standard deviation), the focal errors in %,
the principal-point errors in px, whether each of ici's errors is within 3 of its standard deviations,
COLMAP's registered images, and the time.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from ici_geometry import Intrinsics
from ici_geometry.errors import IciError
from ici_selfcalib.images import calibrate_from_images

REPO = Path(__file__).resolve().parents[1]
SETS = ('fountain_p11', 'castle_p30')
COLMAP_MODELS = ('PINHOLE', 'SIMPLE_RADIAL')
PARAMETERS = ('fx', 'fy', 'u0', 'v0')


@dataclass(frozen=True)
class ImageSet:
    name: str
    images: list[NDArray[np.uint8]]  # BGR, 768x512, in file order
    truth: Intrinsics  # at 768x512
    truth_note: str


@dataclass
class Row:
    set_name: str
    method: str
    result: str  # 'calibrated ...' or 'refused: ...' / 'failed: ...'
    values: dict[str, float] = field(default_factory=dict)  # fx, fy, u0, v0 at 768x512, ici's pixel convention
    std: dict[str, float] = field(default_factory=dict)  # ici only
    registered: str = '-'  # COLMAP: registered / total images
    seconds: float = float('nan')


def load_set(shared: Path, name: str) -> ImageSet:
    """The set's images at 768x512 (BGR) and the truth K scaled to them."""
    if name == 'fountain_p11':
        folder = shared / name / 'images'
        images = [cv2.resize(cv2.imread(str(p)), None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
                  for p in sorted(folder.glob('*.jpg'))]
        truth = Intrinsics.from_matrix(np.loadtxt(folder / 'K.txt')[:3]).scaled(0.25)
        note = ('`images/K.txt` (3072x2048, the K of every `gt_dense_cameras` file) scaled by 0.25; '
                'the images downscaled 4x here with cv2.INTER_AREA')
    elif name == 'castle_p30':
        images = [cv2.imread(str(p)) for p in sorted((shared / name / 'images').glob('*.jpg'))]
        Ks = [np.loadtxt(p, max_rows=3) for p in sorted((shared / name / 'gt_dense_cameras').glob('*.camera'))]
        if not all(np.allclose(K, Ks[0]) for K in Ks):
            raise SystemExit(f'{name}: the ground-truth K differs between views')
        truth = Intrinsics.from_matrix(Ks[0]).scaled(0.25)
        note = ('K of `gt_dense_cameras/*.camera` (3072x2048, the same in all 30 files) scaled by 0.25, as the set\'s '
                'README prescribes; the images are stored at 768x512 (INTER_AREA, JPEG quality 95)')
    else:
        raise SystemExit(f'unknown set {name!r}; known: {", ".join(SETS)}')
    if any(image is None or image.shape[:2] != (512, 768) for image in images):
        raise SystemExit(f'{name}: an image failed to load or is not 768x512')
    return ImageSet(name, images, truth, note)


def run_ici(data: ImageSet) -> Row:
    start = time.perf_counter()
    try:
        c = calibrate_from_images(data.images)
    except IciError as error:
        seconds = time.perf_counter() - start
        message = ' '.join(str(error).split())
        return Row(data.name, 'ici', f'refused ({type(error).__name__}): {message[:150]}', seconds=seconds)
    seconds = time.perf_counter() - start
    lens = ('' if c.distortion is None else ', lens kept: ' + ', '.join(
        f'{name} {value:+.2g}' for name, value in zip(c.distortion.names, c.distortion.coefficients) if value))
    return Row(data.name, 'ici', f'calibrated ({c.method}{lens})',
               values={'fx': c.fx, 'fy': c.fy, 'u0': c.u0, 'v0': c.v0},
               std={name: c.std.get(name, float('nan')) for name in PARAMETERS}, seconds=seconds)


def run_colmap(data: ImageSet, image_dir: Path, work: Path, model: str) -> Row:
    """Extraction, exhaustive matching and incremental mapping with one shared camera of ``model``."""
    import pycolmap

    method = f'COLMAP {model}'
    work.mkdir()
    database, sparse = work / 'database.db', work / 'sparse'
    sparse.mkdir()
    start = time.perf_counter()
    try:
        pycolmap.extract_features(database, image_dir, camera_mode=pycolmap.CameraMode.SINGLE,
                                  reader_options=pycolmap.ImageReaderOptions(camera_model=model))
        pycolmap.match_exhaustive(database)
        reconstructions = pycolmap.incremental_mapping(database, image_dir, sparse)
    except Exception as error:  # noqa: BLE001 - any failure of the pipeline is a result of this method
        return Row(data.name, method, f'failed: {" ".join(str(error).split())[:150]}',
                   seconds=time.perf_counter() - start)
    seconds = time.perf_counter() - start
    if not reconstructions:
        return Row(data.name, method, 'failed: no reconstruction', registered=f'0/{len(data.images)}', seconds=seconds)
    largest = max(reconstructions.values(), key=lambda r: r.num_reg_images())
    cameras = list(largest.cameras.values())
    params = [float(p) for p in cameras[0].params]
    if model == 'PINHOLE':
        fx, fy, cx, cy = params
        extra = ''
    else:
        fx, cx, cy, k = params
        fy = fx
        extra = f', k = {k:+.4f}'
    note = f'calibrated ({len(reconstructions)} reconstruction(s), {len(cameras)} camera(s){extra})'
    return Row(data.name, method, note, values={'fx': fx, 'fy': fy, 'u0': cx - 0.5, 'v0': cy - 0.5},
               registered=f'{largest.num_reg_images()}/{len(data.images)}', seconds=seconds)


def run_set(data: ImageSet) -> list[Row]:
    rows = [run_ici(data)]
    print(format_row(rows[-1], data.truth), file=sys.stderr, flush=True)
    with tempfile.TemporaryDirectory(prefix=f'selfcalib_images_{data.name}_') as tmp:
        image_dir = Path(tmp) / 'images'
        image_dir.mkdir()
        for k, image in enumerate(data.images):  # lossless: COLMAP sees the pixels ici sees
            cv2.imwrite(str(image_dir / f'{k:04d}.png'), image)
        for model in COLMAP_MODELS:
            rows.append(run_colmap(data, image_dir, Path(tmp) / model, model))
            print(format_row(rows[-1], data.truth), file=sys.stderr, flush=True)
    return rows


def format_row(row: Row, truth: Intrinsics) -> str:
    target = {'fx': truth.fx, 'fy': truth.fy, 'u0': truth.u0, 'v0': truth.v0}
    if row.values:
        cells = [f'{row.values[p]:.1f}' + (f' +- {row.std[p]:.1f}' if row.std else '') for p in PARAMETERS]
        error = {p: row.values[p] - target[p] for p in PARAMETERS}
        focal = f'{100 * error["fx"] / truth.fx:+.2f} / {100 * error["fy"] / truth.fy:+.2f}'
        principal = f'{error["u0"]:+.1f} / {error["v0"]:+.1f}'
        within = (' / '.join('yes' if abs(error[p]) <= 3 * row.std[p] else 'no' for p in PARAMETERS)
                  if row.std else '-')
    else:
        cells, focal, principal, within = ['-'] * 4, '-', '-', '-'
    return (f'| {row.set_name} | {row.method} | {row.result} | ' + ' | '.join(cells) +
            f' | {focal} | {principal} | {within} | {row.registered} | {row.seconds:.1f} |')


def summary(sets: list[ImageSet], rows: dict[str, list[Row]]) -> list[str]:
    """What the table shows, one sentence per set (numbers only) and one on COLMAP's principal point."""
    sentences = []
    for data in sets:
        t = data.truth
        parts = []
        for row in rows[data.name]:
            if not row.values:
                parts.append(f'{row.method} {row.result.split(":")[0]} after {row.seconds:.1f} s')
                continue
            errors = (f'focal errors {100 * (row.values["fx"] / t.fx - 1):+.2f} / {100 * (row.values["fy"] / t.fy - 1):+.2f} %')
            if row.std:
                inside = sum(abs(row.values[p] - getattr(t, p)) <= 3 * row.std[p] for p in PARAMETERS)
                errors += (f', principal-point errors {row.values["u0"] - t.u0:+.1f} / {row.values["v0"] - t.v0:+.1f} px, '
                           f'{inside} of 4 parameters within 3 std')
            else:
                errors += f' with {row.registered} images registered'
            parts.append(f'{row.method} calibrates ({errors}) in {row.seconds:.1f} s')
        sentences.append(f'On {data.name}, ' + '; '.join(parts) + '.')
    centre = ((768 - 1) / 2, (512 - 1) / 2)  # ici's convention
    fixed = [data for data in sets if any(r.method.startswith('COLMAP') and r.values and
                                          np.allclose((r.values['u0'], r.values['v0']), centre) for r in rows[data.name])]
    if fixed:
        offsets = ', '.join(f'{centre[0] - d.truth.u0:+.1f} / {centre[1] - d.truth.v0:+.1f} px on {d.name}' for d in fixed)
        sentences.append(f'COLMAP\'s principal point stays at the image centre ({centre[0]}, {centre[1]}), so its '
                         f'principal-point errors are the centre minus the true principal point ({offsets}).')
    return sentences


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', type=Path, default=REPO / 'bench' / 'selfcalib_images.md')
    parser.add_argument('--sets', nargs='+', default=list(SETS), choices=SETS)
    parser.add_argument('--shared', type=Path, default=REPO.parent / 'shared' / 'data', help='the real data (read-only)')
    args = parser.parse_args(argv)
    import pycolmap

    pycolmap.logging.minloglevel = pycolmap.logging.WARNING  # keep COLMAP's per-step INFO lines off stderr
    started = time.time()
    load_before = os.getloadavg()
    sets = [load_set(args.shared, name) for name in args.sets]
    rows = {data.name: run_set(data) for data in sets}
    load_after = os.getloadavg()
    total = time.time() - started

    lines = [
        '# Self-calibration from real images: ici against COLMAP (Strecha sets)', '',
        f'`{" ".join([".venv/bin/python", "bench/selfcalib_images.py", *(argv if argv is not None else sys.argv[1:])])}`', '',
        (f'Machine: {platform.platform()}, {platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}; '
         f'{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC. numpy {np.__version__}, opencv {cv2.__version__}, '
         f'pycolmap {pycolmap.__version__} (CPU). Load average (1, 5, 15 min) {", ".join(f"{v:.2f}" for v in load_before)} '
         f'before the run and {", ".join(f"{v:.2f}" for v in load_after)} after it (another process may share the cores). '
         f'Total run time {total:.0f} s.'), '',
        'Truth (at 768x512; principal point with pixel centres at integer coordinates):', '',
    ]
    for data in sets:
        t = data.truth
        lines.append(f'- {data.name} ({len(data.images)} views): fx {t.fx:.2f}, fy {t.fy:.2f}, u0 {t.u0:.2f}, '
                     f'v0 {t.v0:.2f}; {data.truth_note}.')
    lines += [
        '', ('ici: `calibrate_from_images` with default options, values +- its standard deviations; "within 3 std" '
             'per fx / fy / u0 / v0. COLMAP: one shared camera, default SIFT extraction, exhaustive matching and '
             'incremental mapping; the camera of the largest reconstruction; its principal point -0.5 px (COLMAP puts '
             'the centre of the top-left pixel at (0.5, 0.5)). COLMAP\'s mapper does not refine the principal point by '
             'default (`ba_refine_principal_point` False), so its u0, v0 are its start, the image centre. Errors are '
             'estimate - truth; focal in %, principal point in px. SIMPLE_RADIAL has one f, compared with fx and fy. '
             'Times: ici the whole call (features included, images already in memory); COLMAP extraction + '
             'matching + mapping (reading the PNGs included).'), '',
        '| set | method | result | fx | fy | u0 | v0 | focal error fx / fy % | principal-point error u0 / v0 px | '
        'within 3 std (ici) | images registered (COLMAP) | time s |',
        '|---|---|---|---|---|---|---|---|---|---|---|---|',
    ]
    for data in sets:
        lines += [format_row(row, data.truth) for row in rows[data.name]]
    lines += ['', ' '.join(summary(sets, rows)), '']
    text = '\n'.join(lines)
    args.out.write_text(text)
    print(text)
    return 0


if __name__ == '__main__':
    sys.exit(main())
