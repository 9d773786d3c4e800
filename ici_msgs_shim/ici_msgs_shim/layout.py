"""PointCloud2 layouts of the wire contract, and packing/unpacking against them.

This module is the single definition of how landmark observations and landmark
maps are laid out in ``sensor_msgs/PointCloud2``; the rclpy and rosbags
conversions both go through it. Writers emit exactly the canonical layout;
readers accept what the contract allows (FLOAT64 pixels, fields in any order,
padding) and reject anything else with a :class:`LayoutError` that says why.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ici_geometry.errors import InvalidInput

# sensor_msgs/PointField datatype constants
INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
NUMPY_TYPES: Mapping[int, str] = {
    INT8: 'i1', UINT8: 'u1', INT16: 'i2', UINT16: 'u2',
    INT32: 'i4', UINT32: 'u4', FLOAT32: 'f4', FLOAT64: 'f8',
}
DATATYPE_NAMES: Mapping[int, str] = {
    INT8: 'INT8', UINT8: 'UINT8', INT16: 'INT16', UINT16: 'UINT16',
    INT32: 'INT32', UINT32: 'UINT32', FLOAT32: 'FLOAT32', FLOAT64: 'FLOAT64',
}


class LayoutError(InvalidInput):
    """A PointCloud2 does not follow the wire contract; the message says how."""


@dataclass(frozen=True)
class FieldSpec:
    name: str
    datatype: int  # what writers emit
    offset: int
    accepted: frozenset[int]  # what readers accept


@dataclass(frozen=True)
class CloudLayout:
    """A named set of fields, one point per landmark."""

    name: str
    fields: tuple[FieldSpec, ...]
    point_step: int

    @property
    def dtype(self) -> np.dtype:
        """Little-endian structured dtype of one written point."""
        return np.dtype({
            'names': [f.name for f in self.fields],
            'formats': ['<' + NUMPY_TYPES[f.datatype] for f in self.fields],
            'offsets': [f.offset for f in self.fields],
            'itemsize': self.point_step,
        })


OBSERVATION_LAYOUT = CloudLayout(
    name='landmark observations',
    fields=(
        FieldSpec('id', UINT32, 0, frozenset({UINT32})),
        FieldSpec('u', FLOAT32, 4, frozenset({FLOAT32, FLOAT64})),
        FieldSpec('v', FLOAT32, 8, frozenset({FLOAT32, FLOAT64})),
    ),
    point_step=12,
)

# Map coordinates are written as FLOAT64 so that a YAML map survives the round
# trip through a latched topic exactly; FLOAT32 (the PCL habit) is accepted.
MAP_LAYOUT = CloudLayout(
    name='landmark map',
    fields=(
        FieldSpec('id', UINT32, 0, frozenset({UINT32})),
        FieldSpec('x', FLOAT64, 8, frozenset({FLOAT32, FLOAT64})),
        FieldSpec('y', FLOAT64, 16, frozenset({FLOAT32, FLOAT64})),
        FieldSpec('z', FLOAT64, 24, frozenset({FLOAT32, FLOAT64})),
    ),
    point_step=32,
)


@dataclass(frozen=True)
class PackedCloud:
    """The layout-dependent part of a PointCloud2 (everything but the header)."""

    height: int
    width: int
    fields: tuple[tuple[str, int, int, int], ...]  # (name, offset, datatype, count)
    is_bigendian: bool
    point_step: int
    row_step: int
    data: bytes
    is_dense: bool


def pack(layout: CloudLayout, columns: Mapping[str, NDArray[Any]]) -> PackedCloud:
    """Pack equal-length columns (one per field of ``layout``) into the canonical layout."""
    lengths = {f.name: len(np.asarray(columns[f.name])) for f in layout.fields}
    if len(set(lengths.values())) > 1:
        raise LayoutError(f'{layout.name}: columns differ in length: {lengths}')
    n = next(iter(lengths.values()))
    points = np.zeros(n, dtype=layout.dtype)
    for f in layout.fields:
        points[f.name] = columns[f.name]
    return PackedCloud(
        height=1,
        width=n,
        fields=tuple((f.name, f.offset, f.datatype, 1) for f in layout.fields),
        is_bigendian=False,
        point_step=layout.point_step,
        row_step=layout.point_step * n,
        data=points.tobytes(),
        is_dense=True,
    )


def unpack(
    layout: CloudLayout,
    *,
    height: int,
    width: int,
    fields: Sequence[tuple[str, int, int, int]],
    is_bigendian: bool,
    point_step: int,
    row_step: int,
    data: bytes | memoryview | NDArray[np.uint8],
) -> dict[str, NDArray[Any]]:
    """Read the columns of ``layout`` from a PointCloud2's parts, validating the layout.

    Returns one array per field, widened to uint32 / float64. Raises
    :class:`LayoutError` naming the first violation of the contract.
    """
    where = layout.name
    if is_bigendian:
        raise LayoutError(f'{where}: big-endian data; the contract is little-endian')
    n = height * width
    if n > 0 and height != 1:
        raise LayoutError(f'{where}: height is {height}; the contract is an unordered cloud, height 1')
    by_name: dict[str, tuple[int, int, int]] = {}
    for name, offset, datatype, count in fields:
        if name in by_name:
            raise LayoutError(f'{where}: field {name!r} appears twice')
        by_name[name] = (offset, datatype, count)
    spans = []
    for spec in layout.fields:
        if spec.name not in by_name:
            have = ', '.join(repr(k) for k in by_name) or 'none'
            raise LayoutError(f'{where}: missing field {spec.name!r} (fields: {have})')
        offset, datatype, count = by_name[spec.name]
        if datatype not in spec.accepted:
            want = ' or '.join(sorted(DATATYPE_NAMES[d] for d in spec.accepted))
            got = DATATYPE_NAMES.get(datatype, f'unknown datatype {datatype}')
            raise LayoutError(f'{where}: field {spec.name!r} is {got}; expected {want}')
        if count != 1:
            raise LayoutError(f'{where}: field {spec.name!r} has count {count}; expected 1')
        size = np.dtype(NUMPY_TYPES[datatype]).itemsize
        if offset < 0 or offset + size > point_step:
            raise LayoutError(
                f'{where}: field {spec.name!r} at offset {offset} ({size} bytes) '
                f'does not fit in point_step {point_step}',
            )
        spans.append((offset, offset + size, spec.name))
    spans.sort()
    for (_, end, a), (start, _, b) in zip(spans, spans[1:]):
        if start < end:
            raise LayoutError(f'{where}: fields {a!r} and {b!r} overlap')
    if n > 0 and row_step < point_step * width:
        raise LayoutError(f'{where}: row_step {row_step} < point_step {point_step} x width {width}')
    buffer = np.frombuffer(data, dtype=np.uint8)
    expected = row_step * height if n > 0 else 0
    if buffer.size != expected:
        raise LayoutError(
            f'{where}: data has {buffer.size} bytes; row_step {row_step} x height {height} '
            f'says {expected}',
        )
    if n == 0:
        return {
            spec.name: np.zeros(0, dtype=np.uint32 if spec.datatype == UINT32 else np.float64)
            for spec in layout.fields
        }
    dtype = np.dtype({
        'names': [spec.name for spec in layout.fields],
        'formats': ['<' + NUMPY_TYPES[by_name[spec.name][1]] for spec in layout.fields],
        'offsets': [by_name[spec.name][0] for spec in layout.fields],
        'itemsize': point_step,
    })
    points = np.frombuffer(buffer[: point_step * width].tobytes(), dtype=dtype, count=width)
    return {
        spec.name: points[spec.name].astype(np.uint32 if spec.datatype == UINT32 else np.float64)
        for spec in layout.fields
    }
