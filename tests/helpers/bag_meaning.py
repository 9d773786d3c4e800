"""Comparing bags by what their messages say, not by their bytes.

A regenerated bag must carry the same messages as the committed one, but not
necessarily the same bytes: its float64 ground truth (poses, K) comes out of
LAPACK/BLAS calls (RQ, SVD, products) and numpy's SIMD ufuncs, whose kernels
are picked by the CPU (AVX-512, AVX2, SSE, ...) and round differently in the
last bits. So messages are decoded and compared field by field:

* topics, types, counts, offered QoS, stamps, frame ids, strings, every integer
  field and every byte of image data exactly;
* float64 fields to ``FLOAT64_RTOL`` relative (``FLOAT64_ATOL`` absolute for
  components near zero of quantities of order one, such as quaternions). The
  computations behind them are a few dozen flops on well-conditioned 3x3/3x4
  matrices: different summation orders and FMA contraction change results by a
  few ulp (2.2e-16) times a condition number below 1e3, so 1e-12 leaves a margin
  of ~10x, while any real change of a generator (another seed, a changed
  formula, a unit error) moves values by far more;
* float32 fields of PointCloud2 data (pixels, rounded from float64) to one
  float32 ulp: inputs that differ in their last float64 bits can round to
  neighbouring float32 values, never further apart.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from ici_msgs_shim import load_landmark_map
from ici_msgs_shim.bagio import bag_info, read_messages
from ici_msgs_shim.layout import NUMPY_TYPES

FLOAT64_RTOL = 1e-12
FLOAT64_ATOL = 1e-12
FLOAT32_ULP = 2.0**-23  # relative spacing of float32: |a - b| <= ulp(max(|a|, |b|)) <= 2^-23 max(|a|, |b|)
VOLATILE_CUSTOM_DATA = {'ici.command'}  # names the output path and --force; the rest must match


def _float_differences(a: np.ndarray, b: np.ndarray, where: str, rtol: float, atol: float) -> Iterator[str]:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        yield f'{where}: shape {a.shape} != {b.shape}'
        return
    same_nan = np.isnan(a) & np.isnan(b)
    close = np.isclose(a, b, rtol=rtol, atol=atol) | same_nan
    if not np.all(close):
        k = int(np.flatnonzero(~close.ravel())[0])
        yield (f'{where}: {int((~close).sum())} of {close.size} values differ beyond rtol {rtol:g}, '
               f'e.g. {float(a.ravel()[k])!r} != {float(b.ravel()[k])!r}')


def _cloud_differences(a: Any, b: Any, where: str) -> Iterator[str]:
    """PointCloud2: layout exactly, then each field's values, decoded with the fields' own types."""
    for name in ('height', 'width', 'is_bigendian', 'point_step', 'row_step', 'is_dense'):
        if getattr(a, name) != getattr(b, name):
            yield f'{where}.{name}: {getattr(a, name)!r} != {getattr(b, name)!r}'
    yield from message_differences(a.header, b.header, f'{where}.header')
    yield from message_differences(a.fields, b.fields, f'{where}.fields')
    if a.data.size != b.data.size:
        yield f'{where}.data: {a.data.size} != {b.data.size} bytes'
    if a.data.size != b.data.size or a.fields != b.fields:
        return  # reported above; the values cannot be paired
    endian = '>' if a.is_bigendian else '<'
    dtype = np.dtype({
        'names': [f.name for f in a.fields], 'formats': [endian + NUMPY_TYPES[f.datatype] for f in a.fields],
        'offsets': [f.offset for f in a.fields], 'itemsize': a.point_step,
    })
    count = a.height * a.width
    pa = np.frombuffer(a.data.tobytes(), dtype=dtype, count=count)  # row padding, if any, is not compared
    pb = np.frombuffer(b.data.tobytes(), dtype=dtype, count=count)
    for name in dtype.names:
        va, vb = pa[name], pb[name]
        if va.dtype.kind != 'f':
            if not np.array_equal(va, vb):
                yield f'{where}.data[{name}]: {int(np.sum(va != vb))} of {va.size} integer values differ'
        elif va.dtype.itemsize == 4:
            scale = np.maximum(np.abs(va.astype(float)), np.abs(vb.astype(float)))
            within_ulp = np.abs(va.astype(float) - vb.astype(float)) <= FLOAT32_ULP * scale + FLOAT64_ATOL
            if not np.all(within_ulp):
                k = int(np.flatnonzero(~within_ulp)[0])
                yield (f'{where}.data[{name}]: {int((~within_ulp).sum())} of {va.size} float32 values differ by more '
                       f'than one ulp, e.g. {float(va[k])!r} != {float(vb[k])!r}')
        else:
            yield from _float_differences(va, vb, f'{where}.data[{name}]', FLOAT64_RTOL, FLOAT64_ATOL)


def message_differences(a: Any, b: Any, where: str = 'message') -> Iterator[str]:
    """What differs between two decoded rosbags messages (or their parts), by the rules above."""
    if type(a) is not type(b) and not (isinstance(a, (int, float)) and isinstance(b, (int, float))):
        yield f'{where}: {type(a).__name__} != {type(b).__name__}'
    elif getattr(a, '__msgtype__', None) == 'sensor_msgs/msg/PointCloud2':
        yield from _cloud_differences(a, b, where)
    elif dataclasses.is_dataclass(a):
        for field in dataclasses.fields(a):
            yield from message_differences(getattr(a, field.name), getattr(b, field.name), f'{where}.{field.name}')
    elif isinstance(a, np.ndarray):
        if a.dtype != b.dtype or a.shape != b.shape:
            yield f'{where}: {a.dtype}{a.shape} != {b.dtype}{b.shape}'
        elif a.dtype.kind == 'f':
            yield from _float_differences(a, b, where, FLOAT64_RTOL, FLOAT64_ATOL)
        elif not np.array_equal(a, b):
            yield f'{where}: {int(np.sum(a != b))} of {a.size} values differ'
    elif isinstance(a, (list, tuple)):
        if len(a) != len(b):
            yield f'{where}: {len(a)} != {len(b)} elements'
        else:
            for k, (x, y) in enumerate(zip(a, b)):
                yield from message_differences(x, y, f'{where}[{k}]')
    elif isinstance(a, float) or isinstance(b, float):
        yield from _float_differences(np.array(a), np.array(b), where, FLOAT64_RTOL, FLOAT64_ATOL)
    elif a != b:
        yield f'{where}: {a!r} != {b!r}'


def bag_differences(fresh: Path, committed: Path, limit: int = 10) -> list[str]:
    """Up to ``limit`` differences in meaning between two bags (empty: the same messages)."""
    info_a, info_b = bag_info(fresh), bag_info(committed)
    differences = []
    summary_a = sorted((t.name, t.msgtype, t.count, repr(t.offered_qos)) for t in info_a.topics)
    summary_b = sorted((t.name, t.msgtype, t.count, repr(t.offered_qos)) for t in info_b.topics)
    if summary_a != summary_b:
        differences.append(f'topics: {summary_a} != {summary_b}')
    custom_a = {k: v for k, v in info_a.custom_data.items() if k not in VOLATILE_CUSTOM_DATA}
    custom_b = {k: v for k, v in info_b.custom_data.items() if k not in VOLATILE_CUSTOM_DATA}
    if custom_a != custom_b:
        differences.append(f'custom data: {custom_a} != {custom_b}')
    messages_a, messages_b = list(read_messages(fresh)), list(read_messages(committed))
    if len(messages_a) != len(messages_b):
        differences.append(f'{len(messages_a)} != {len(messages_b)} messages')
    for k, ((topic_a, stamp_a, msg_a), (topic_b, stamp_b, msg_b)) in enumerate(zip(messages_a, messages_b)):
        if (topic_a, stamp_a) != (topic_b, stamp_b):
            differences.append(f'message {k}: {topic_a} at {stamp_a} != {topic_b} at {stamp_b}')
        else:
            differences.extend(message_differences(msg_a, msg_b, f'message {k} ({topic_a} at {stamp_a})'))
        if len(differences) >= limit:
            break
    return differences[:limit]


def map_differences(fresh: Path, committed: Path) -> list[str]:
    """Landmark-map YAML files compared as maps: frame and ids exactly, coordinates to FLOAT64_RTOL."""
    a, b = load_landmark_map(fresh), load_landmark_map(committed)
    differences = []
    if a.frame_id != b.frame_id:
        differences.append(f'frame_id {a.frame_id!r} != {b.frame_id!r}')
    if not np.array_equal(a.ids, b.ids):
        differences.append('landmark ids differ')
    else:
        differences.extend(_float_differences(a.points, b.points, 'points', FLOAT64_RTOL, FLOAT64_ATOL))
    return differences
