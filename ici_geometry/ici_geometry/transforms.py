"""Rigid transforms between named frames, as TF carries them, and a small transform buffer.

A :class:`Rigid` ``T`` is the pose of a child frame in its parent, ``x_parent = T.R @ x_child +
T.t``: exactly what a ``geometry_msgs/TransformStamped`` with ``header.frame_id = parent`` and
``child_frame_id = child`` holds (REP 103). ``a @ b`` composes (``parent_from_child`` of a chain),
``~a`` inverts.

:class:`TransformBuffer` is the part of tf2's buffer the localizer needs where tf2 is not
installed: edges child -> parent, static or time-stamped (a bounded history, interpolated
linearly in translation and along the geodesic in rotation, as tf2 does), and a lookup of any
frame in any other through their common ancestor.

:func:`carried_pose_covariance` carries a pose covariance through a fixed offset (the camera's
mounting on the robot's base), so the base's ``PoseWithCovarianceStamped`` is as certain as the
camera's measurement makes it and no more.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry.errors import IciError, InvalidInput
from ici_geometry.rotations import (
    hat,
    quaternion_xyzw_from_rotation,
    rotation_from_quaternion_xyzw,
    rotation_from_rotvec,
    rotvec_from_rotation,
)


class TransformUnavailable(IciError):
    """No transform between two frames at the time asked: frames not connected, or no data near it."""

    kind = 'transform_unavailable'


@dataclass(frozen=True)
class Rigid:
    """The pose of a child frame in its parent: ``x_parent = R @ x_child + t``."""

    R: NDArray[np.float64]
    t: NDArray[np.float64]

    @classmethod
    def identity(cls) -> Rigid:
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_xyz_quaternion(cls, values: ArrayLike) -> Rigid:
        """From ``[x, y, z, qx, qy, qz, qw]`` (a TF transform; the quaternion is normalised).

        InvalidInput for anything else: wrong length, non-finite values, a zero quaternion.
        """
        try:
            v = np.asarray(values, dtype=np.float64).ravel()
        except (TypeError, ValueError):
            v = np.array([])
        if v.shape != (7,) or not np.all(np.isfinite(v)):
            raise InvalidInput(f'a transform is [x, y, z, qx, qy, qz, qw] (7 finite numbers); got {values!r}')
        return cls(rotation_from_quaternion_xyzw(v[3:]), v[:3].copy())

    @classmethod
    def camera_in_world(cls, R: ArrayLike, t: ArrayLike) -> Rigid:  # noqa: N803
        """The camera frame's pose in the world from ici's world-to-camera ``x_cam = R @ X + t``."""
        R = np.asarray(R, dtype=np.float64)  # noqa: N806
        return cls(R.T.copy(), -R.T @ np.asarray(t, dtype=np.float64))

    def xyz_quaternion(self) -> NDArray[np.float64]:
        """``[x, y, z, qx, qy, qz, qw]`` with qw >= 0."""
        return np.concatenate([self.t, quaternion_xyzw_from_rotation(self.R)])

    def __matmul__(self, other: Rigid) -> Rigid:
        """``a @ b``: b's child in a's parent (a's child must be b's parent)."""
        return Rigid(self.R @ other.R, self.R @ other.t + self.t)

    def __invert__(self) -> Rigid:
        return Rigid(self.R.T.copy(), -self.R.T @ self.t)

    def apply(self, points: ArrayLike) -> NDArray[np.float64]:
        """Points (n, 3) or (3,) of the child frame in the parent frame."""
        return np.asarray(points, dtype=np.float64) @ self.R.T + self.t


def interpolate(a: Rigid, b: Rigid, fraction: float) -> Rigid:
    """The transform ``fraction`` of the way from a (0) to b (1): linear in t, geodesic in R."""
    step = rotation_from_rotvec(fraction * rotvec_from_rotation(b.R @ a.R.T))
    return Rigid(step @ a.R, (1.0 - fraction) * a.t + fraction * b.t)


def carried_pose_covariance(child_in_world: Rigid, offset: Rigid, covariance: ArrayLike) -> NDArray[np.float64]:
    """Covariance of ``child_in_world @ offset`` from that of ``child_in_world``; 6x6 over (x, y, z, rot X, Y, Z).

    Both covariances are as PoseWithCovariance defines them (REP 103): the position in the world
    frame, the rotation a small rotation about the world's fixed axes, ``R = exp([d]x) R0``. The
    offset is exact (a surveyed mounting), so the rotation error is the same for both frames and
    the offset's lever arm ``a = R0 @ offset.t`` turns it into position error: ``p' = p + exp([d]x) a``,
    ``dp' = dp - [a]x d``, i.e. ``J = [[I, -[a]x], [0, I]]`` and the result is ``J C J^T``.
    """
    covariance = np.asarray(covariance, dtype=np.float64)
    if covariance.shape != (6, 6):
        raise InvalidInput(f'a pose covariance is 6x6; got {covariance.shape}')
    J = carried_pose_jacobian(child_in_world, offset)  # noqa: N806
    carried = J @ covariance @ J.T
    return 0.5 * (carried + carried.T)


def carried_pose_jacobian(child_in_world: Rigid, offset: Rigid) -> NDArray[np.float64]:
    """d(pose of ``child_in_world @ offset``) / d(pose of ``child_in_world``), in the error model above."""
    J = np.eye(6)  # noqa: N806
    J[:3, 3:] = -hat(child_in_world.R @ offset.t)
    return J


@dataclass
class _Edge:
    """A child frame's transform to its parent: one value if static, else a history by stamp."""

    parent: str
    static: bool
    stamps: list[int] = field(default_factory=list)
    values: list[Rigid] = field(default_factory=list)


class TransformBuffer:
    """The transforms seen on /tf and /tf_static, looked up between any two connected frames.

    ``cache_s`` bounds each dynamic edge's history (tf2's default is 10 s). A lookup at a time
    between two stamps of an edge interpolates; outside its history it takes the nearest value if
    that is within ``tolerance_s`` of the time asked, and otherwise raises
    :class:`TransformUnavailable` rather than extrapolate.
    """

    MAX_DEPTH = 100  # a deeper chain is a loop (a frame republished as its own ancestor)

    def __init__(self, cache_s: float = 10.0) -> None:
        self.cache_ns = round(cache_s * 1e9)
        self._edges: dict[str, _Edge] = {}

    def frames(self) -> set[str]:
        return set(self._edges) | {edge.parent for edge in self._edges.values()}

    def set_transform(self, parent: str, child: str, transform: Rigid, stamp_ns: int, *, static: bool = False) -> None:
        """Record ``child``'s pose in ``parent`` at ``stamp_ns``; InvalidInput for an unusable one."""
        if not parent or not child or parent == child:
            raise InvalidInput(f'a transform needs two different, non-empty frames; got {parent!r} -> {child!r}')
        if not (np.all(np.isfinite(transform.R)) and np.all(np.isfinite(transform.t))):
            raise InvalidInput(f'transform {parent!r} -> {child!r} is not finite')
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:  # tf2 also lets the latest parent win
            edge = self._edges[child] = _Edge(parent, static)
        if static:
            edge.stamps, edge.values = [stamp_ns], [transform]
            return
        index = bisect.bisect_left(edge.stamps, stamp_ns)
        if index < len(edge.stamps) and edge.stamps[index] == stamp_ns:
            edge.values[index] = transform
        else:
            edge.stamps.insert(index, stamp_ns)
            edge.values.insert(index, transform)
        cut = bisect.bisect_left(edge.stamps, edge.stamps[-1] - self.cache_ns)
        del edge.stamps[:cut], edge.values[:cut]

    def lookup(self, target: str, source: str, stamp_ns: int | None = None, tolerance_s: float = 0.0) -> Rigid:
        """``source``'s pose in ``target`` (``x_target = T @ x_source``) at ``stamp_ns`` (None: the latest)."""
        if target == source:
            return Rigid.identity()
        up_source, up_target = self._chain(source), self._chain(target)
        ancestors = [frame for frame, _ in up_target]
        common = next((frame for frame, _ in up_source if frame in ancestors), None)
        if common is None:
            raise TransformUnavailable(f'frames {target!r} and {source!r} are not connected'
                                       + ('' if self._edges else ' (no transforms received)'))
        tolerance_ns = round(tolerance_s * 1e9)
        source_in_common = self._along(up_source, common, stamp_ns, tolerance_ns)
        target_in_common = self._along(up_target, common, stamp_ns, tolerance_ns)
        return ~target_in_common @ source_in_common

    def can_transform(self, target: str, source: str) -> bool:
        """Whether the two frames are connected (at the latest time)."""
        try:
            self.lookup(target, source, None)
        except TransformUnavailable:
            return False
        return True

    def _chain(self, frame: str) -> list[tuple[str, _Edge | None]]:
        """[(frame, its edge to the next), (parent, ...), ..., (root, None)]."""
        chain: list[tuple[str, _Edge | None]] = []
        while frame in self._edges and len(chain) < self.MAX_DEPTH:
            chain.append((frame, self._edges[frame]))
            frame = self._edges[frame].parent
        if len(chain) >= self.MAX_DEPTH:
            raise TransformUnavailable(f'the frames above {chain[0][0]!r} form a loop')
        chain.append((frame, None))
        return chain

    def _along(self, chain: Sequence[tuple[str, _Edge | None]], ancestor: str, stamp_ns: int | None,
               tolerance_ns: int) -> Rigid:
        """The first frame of ``chain`` in ``ancestor``."""
        pose = Rigid.identity()
        for frame, edge in chain:
            if frame == ancestor:
                return pose
            assert edge is not None  # the ancestor is on the chain
            pose = self._value(frame, edge, stamp_ns, tolerance_ns) @ pose
        raise AssertionError('ancestor not on the chain')  # pragma: no cover

    @staticmethod
    def _value(child: str, edge: _Edge, stamp_ns: int | None, tolerance_ns: int) -> Rigid:
        if edge.static or stamp_ns is None:
            return edge.values[-1]
        index = bisect.bisect_left(edge.stamps, stamp_ns)
        if index < len(edge.stamps) and edge.stamps[index] == stamp_ns:
            return edge.values[index]
        if 0 < index < len(edge.stamps):
            before, after = edge.stamps[index - 1], edge.stamps[index]
            return interpolate(edge.values[index - 1], edge.values[index], (stamp_ns - before) / (after - before))
        nearest = 0 if index == 0 else len(edge.stamps) - 1
        gap_ns = abs(stamp_ns - edge.stamps[nearest])
        if gap_ns <= tolerance_ns:
            return edge.values[nearest]
        side = 'before the first' if index == 0 else 'after the latest'
        raise TransformUnavailable(f'{edge.parent!r} -> {child!r} at {stamp_ns} ns: {gap_ns / 1e9:.3f} s {side} '
                                   f'transform (tolerance {tolerance_ns / 1e9:g} s)')
