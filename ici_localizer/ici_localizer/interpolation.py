"""Interpolation of a camera pose and of image measurements from known stations (Werman et al., Sec. 5.2, 5.3).

* :func:`interpolate_pose` (Sec. 5.2, "3-D interpolation"): N - 1 stations with known
  poses, one with an unknown pose, n landmarks of unknown structure, every intrinsic
  unknown and free to vary per view. 3n + 6 unknowns against 2N(n - 2) invariants:
  N >= 4 and n >= 5. Two methods: the paper's two stages (structure from the known
  stations by Sec. 5.1, then the pose of the last by Sec. 4.1) and the joint fit of
  all the unknowns, started from the two stages.
* :func:`interpolate_invariants` (Sec. 5.3, "2-D interpolation"): every pose known, the
  image of one station unknown; 3n + 2(n - 2) unknowns: N = 4 and n >= 4, or N = 6 and
  n >= 3. The structure from the other stations, projected into the station, gives its
  normalised coordinates and so its invariants J, K (which do not depend on the
  station's intrinsics) and, with its intrinsics, its pixels.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ici_geometry import Intrinsics
from ici_geometry.errors import InvalidInput, Refuted
from ici_geometry.least_squares import explained_by_noise
from ici_localizer.motion import GeneralMotion
from ici_localizer.pose import PoseEstimate, estimate_pose
from ici_localizer.residuals import landmark_whitened_costs
from ici_localizer.structure import (
    StructureProblem,
    StructureState,
    _flatten,
    _validated_intrinsics,
    _validated_poses,
    fit_noise,
    fit_structure,
    triangulate_known_motion,
)

METHODS = ('joint', 'two_stage')


def interpolate_pose(
    poses: Sequence[tuple[ArrayLike, ArrayLike] | None],
    observations: Sequence[Mapping[Hashable, ArrayLike]],
    *,
    method: str = 'joint',
    sigma_px: float = 1.0,
) -> PoseEstimate:
    """The pose (and intrinsics) of the one station whose entry in ``poses`` is None (Sec. 5.2).

    Args:
        poses: one (R, t) per station (x_cam = R @ X + t), None for the station to interpolate.
        observations: one dict per station, landmark id -> (u, v); the landmarks' positions are unknown.
        method: ``joint`` (every unknown fitted together, started from the two stages) or
            ``two_stage`` (the paper's: structure from the known stations, then the pose). The
            two-stage covariance treats the triangulated landmarks as exact, so it is too small
            (measured: its squared Mahalanobis centre error averages ~6 where 3 is right); the
            joint fit's includes the structure's uncertainty, which is why it is the default.
        sigma_px: the pixels' noise: for the covariance when the fit is not redundant enough to estimate
            it, and the level the fits' residuals must be explained by (else Refuted).

    Returns:
        A :class:`~ici_localizer.pose.PoseEstimate` of the station, as :func:`estimate_pose` gives;
        ``inliers`` marks the station's observations (in their dict order) that were used.

    Raises:
        InvalidInput: not exactly one unknown station, fewer than 4 stations or 5 landmarks seen
            by the station and 3 known stations; Degenerate, NoSolution as the two stages raise them;
        Refuted: a stage's residuals are more than ``sigma_px`` explains.
    """
    if method not in METHODS:
        raise InvalidInput(f'method must be one of {METHODS}, got {method!r}')
    unknown = [i for i, pose in enumerate(poses) if pose is None]
    if len(unknown) != 1:
        raise InvalidInput(f'exactly one pose must be None (the station to interpolate), got {len(unknown)}')
    station = unknown[0]
    if len(poses) < 4:
        raise InvalidInput(f'pose interpolation needs N >= 4 stations (2N(n - 2) >= 3n + 6), got {len(poses)}')
    if len(observations) != len(poses):
        raise InvalidInput(f'{len(poses)} poses but {len(observations)} observation sets')
    known = [i for i in range(len(poses)) if i != station]
    structure = triangulate_known_motion([poses[i] for i in known], [observations[i] for i in known], sigma_px=sigma_px)
    seen = observations[station]
    ids = [pid for pid in seen if pid in structure]
    if len(ids) < 5:
        raise InvalidInput(f'the station sees {len(ids)} landmarks that the known stations triangulate; '
                           f'pose interpolation needs n >= 5')
    world = np.array([structure[pid].position for pid in ids])
    pixels = np.array([np.asarray(seen[pid], dtype=float) for pid in ids])
    first = estimate_pose(world, pixels, prior_sigma_px=sigma_px)
    cost = _station_cost(first, world, pixels, [structure[pid].covariance for pid in ids], sigma_px)
    if not explained_by_noise(cost, first.dof, 1.0):
        raise Refuted(f'the station\'s pixels are not the images of the triangulated landmarks: whitened by the pixel '
                      f'noise sigma_px {sigma_px:g} and the landmarks\' covariances, chi-square {cost:.0f} with '
                      f'{first.dof} dof')
    used = np.array([pid in structure for pid in seen])
    if method == 'two_stage':
        return replace(first, inliers=used)
    return _joint(poses, observations, station, first, structure, used, sigma_px)


def _station_cost(estimate: PoseEstimate, world, pixels, covariances, sigma_px: float) -> float:
    """Sum of r^T C^-1 r over the station's landmarks: whitened by the pixel noise and each landmark's uncertainty."""
    costs, _ = landmark_whitened_costs(estimate.R, estimate.t, estimate.intrinsics, world, pixels,
                                       np.array(covariances), sigma_px)
    return float(costs.sum())


def _joint(poses, observations, station: int, first: PoseEstimate, structure, used, sigma_px: float) -> PoseEstimate:
    """Every view's intrinsics, every point and the station's pose together, from the two stages."""
    known_poses = [pose if pose is not None else (first.R, first.t) for pose in poses]
    Rs, ts = _validated_poses(known_poses)
    rejected: dict = {}
    ids, obs = _flatten([{pid: uv for pid, uv in view.items() if pid in structure} for view in observations], 3, rejected)
    points = np.array([structure[pid].position for pid in ids])
    k = np.array([[K.fx, K.fy, K.u0, K.v0, K.skew] for K in structure.intrinsics])
    k = np.insert(k, station, [first.fx, first.fy, first.u0, first.v0, 0.0], axis=0)
    problem = StructureProblem(Rs, ts, obs, estimate_k=True, station_views=(station,))
    fit = fit_structure(problem, StructureState(points, k, (GeneralMotion().state_from_pose(first.R, first.t),)))
    sigma, dof = fit_noise(fit, problem, sigma_px)
    if not explained_by_noise(fit.cost, dof, sigma_px):
        raise Refuted(f'the joint fit leaves {sigma:.2f} px noise, more than sigma_px {sigma_px:g} explains '
                      f'(chi-square, {dof} dof): the known poses and the pixels do not agree')
    _, camera_covariance = fit.linearization.covariances(sigma)
    state = fit.state
    mine = obs.view == station
    residuals = problem.jacobians(state)[0][mine]
    fx, fy, u0, v0, _ = state.k[station]
    return PoseEstimate(
        R=state.stations[0].R, t=state.stations[0].t, fx=float(fx), fy=float(fy), u0=float(u0), v0=float(v0),
        covariance=camera_covariance[-6:, -6:], inliers=used, rms_px=float(np.sqrt(np.mean(residuals**2))),
        motion='general', unknown_intrinsics='fx fy u0 v0', iterations=fit.iterations, solutions=0,
        sigma_px=sigma, dof=max(dof, 0), converged=fit.converged,
    )


@dataclass(frozen=True)
class PredictedImage:
    """What a station with a known pose would see (Sec. 5.3): per landmark id, in ``ids`` order.

    ``normalized``: (n, 2) a = x/z, b = y/z; ``pixels``: (n, 2) with the station's intrinsics, else None;
    ``covariance``: (n, 2, 2) of the normalised coordinates (first order, from the structure's).
    """

    ids: list[Hashable]
    normalized: NDArray[np.float64]
    covariance: NDArray[np.float64]
    pixels: NDArray[np.float64] | None

    def J(self, i: Hashable, j: Hashable, k: Hashable) -> float:  # noqa: N802 - the paper's name
        """J_ijk = (u_i - u_j) / (u_i - u_k), the same in pixels or normalised coordinates (Eq. 16)."""
        a = self._coordinate(0)
        return float((a[i] - a[j]) / (a[i] - a[k]))

    def K(self, i: Hashable, j: Hashable, k: Hashable) -> float:  # noqa: N802 - the paper's name
        """K_ijk = (v_i - v_j) / (v_i - v_k) (Eq. 16)."""
        b = self._coordinate(1)
        return float((b[i] - b[j]) / (b[i] - b[k]))

    def _coordinate(self, axis: int) -> dict[Hashable, float]:
        return {pid: float(self.normalized[n, axis]) for n, pid in enumerate(self.ids)}


def interpolate_invariants(
    poses: Sequence[tuple[ArrayLike, ArrayLike]],
    observations: Sequence[Mapping[Hashable, ArrayLike] | None],
    station: int,
    *,
    intrinsics: ArrayLike | Intrinsics | None = None,
) -> PredictedImage:
    """The image measurements expected at ``station`` (its pose known, its image not) from the other stations.

    Args:
        poses: one (R, t) per station, all known.
        observations: one dict per station (id -> (u, v)); the station's entry is ignored (may be None).
        station: index of the station to predict.
        intrinsics: the station's 3 x 3 K (or Intrinsics), to predict pixels as well as invariants.

    Raises:
        InvalidInput: the counting condition of Sec. 5.3 is not met (N = 4 with n >= 4, or N = 6
            with n >= 3: the other stations must triangulate the landmarks).
    """
    if not 0 <= station < len(poses):
        raise InvalidInput(f'station {station} is not one of the {len(poses)} stations')
    if len(observations) != len(poses):
        raise InvalidInput(f'{len(poses)} poses but {len(observations)} observation sets')
    others = [i for i in range(len(poses)) if i != station]
    structure = triangulate_known_motion([poses[i] for i in others], [observations[i] for i in others])
    ids = list(structure)
    if len(ids) < 3:
        raise InvalidInput(f'the other stations triangulate {len(ids)} landmarks; 2-D interpolation needs n >= 3')
    (R,), (t,) = _validated_poses([poses[station]])  # noqa: N806
    X = np.array([structure[pid].position for pid in ids])  # noqa: N806
    xc = X @ R.T + t
    if np.any(xc[:, 2] <= 0):
        behind = [ids[i] for i in np.flatnonzero(xc[:, 2] <= 0)]
        raise InvalidInput(f'landmarks {behind[:5]} are behind the station: it cannot see them')
    z = xc[:, 2]
    normalized = xc[:, :2] / z[:, None]
    # d(a, b)/dX = [[1/z, 0, -a/z], [0, 1/z, -b/z]] R
    jac = np.zeros((len(ids), 2, 3))
    jac[:, 0, 0], jac[:, 0, 2] = 1 / z, -normalized[:, 0] / z
    jac[:, 1, 1], jac[:, 1, 2] = 1 / z, -normalized[:, 1] / z
    jac = jac @ R
    covariance = np.einsum('nai,nij,nbj->nab', jac, np.array([structure[pid].covariance for pid in ids]), jac)
    pixels = None
    if intrinsics is not None:
        fx, fy, u0, v0, skew = _validated_intrinsics([intrinsics], 1)[0]
        pixels = np.column_stack([fx * normalized[:, 0] + skew * normalized[:, 1] + u0, fy * normalized[:, 1] + v0])
    return PredictedImage(ids, normalized, covariance, pixels)
