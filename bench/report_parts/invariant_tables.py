"""The experiments of Werman, Banerjee, Dutta Roy and Qiu, "Inner Camera Invariants and Their Applications" (Sec. 7).

Every experiment of the paper's Sec. 7 (its Tables 1-17) is run again with ici's code, and shown in
the paper's layout with the same quantities: general pose (Sec. 4.1, Tables 1-2), the two special
cases (4.2, 4.3: Tables 3-4), 3-D and 2-D interpolation (5.2, 5.3: Tables 5-8), structure from known
motion (5.1: Tables 9-10), planar motion and structure (6.1: Table 11) and general pose and structure
(6.2: Tables 12-17). The calls are ici's public API: ``estimate_pose`` (with the closed forms of
``special_cases``), ``triangulate_known_motion``, ``interpolate_pose``, ``interpolate_invariants``,
``planar_motion_and_structure`` and ``pose_and_structure``.

The synthetic scenes rebuild the paper's set-up from what it prints: its calibration grid
("Landmark I", in mm) seen from the camera stations whose calibration values it lists, by a zooming
camera (new intrinsics in every view). The real data are the VGG sets (``ici_msgs_shim.vgg``), whose
P = K [R | t] is the "Calib." column. The paper's own numbers come from its own grid and model house
and are quoted beside ours, not compared one to one.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cache
from itertools import combinations
from typing import Any, TypeVar

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from ici_geometry import IciError, Intrinsics, look_at, rotation_angle_deg
from ici_geometry.scene import SceneFrame, observed_frame
from ici_localizer import (
    estimate_pose,
    interpolate_invariants,
    interpolate_pose,
    planar_motion_and_structure,
    pose_and_structure,
    triangulate_known_motion,
)
from ici_localizer.invariants import choose_base_pair, ratio_invariants
from ici_localizer.minimal import solve_p5_zero_skew
from ici_localizer.special_cases import rotation_y_pose, rotation_z_pose
from report_parts.common import SHARED_DATA, Context, bench_module, table

TITLE = "Inner camera invariants: the paper's experiments (Werman et al., Sec. 7, Tables 1-17)"

T = TypeVar('T')
Pose = tuple[NDArray[np.float64], NDArray[np.float64]]
Six = tuple[float, float, float, float, float, float]  # (R_x, R_y, R_z) in degrees, (t_x, t_y, t_z) in mm

IMAGE_SIZE = (640, 480)
SIGMA_PX = 0.5  # the noise of the sample tables: hand-picked corners, as the paper's were (it states none)
SIGMAS = (0.5, 1.0)  # the noise levels of the spread tables
VGG_SETS = ('model_house', 'merton1', 'wadham')

# ------------------------------------------------------------------ the paper's numbers (its own data)
# Tables 1-2 (Sec. 7.1), per pose: (Calib., ICI), each (R_x, R_y, R_z deg, t_x, t_y, t_z mm)
PAPER_TABLE_1: dict[str, tuple[Six, Six]] = {
    'Pose 1': ((0.376, -4.795, 0.649, -694.802, 24.189, 1041.215), (1.906, -6.518, 0.509, -728.196, 17.798, 1087.956)),
    'Pose 2': ((0.003, -28.727, 0.316, -434.520, 18.000, 822.988), (-0.252, -28.449, 0.454, -434.542, 17.971, 822.989)),
}
PAPER_TABLE_2: dict[str, tuple[Six, Six]] = {
    'Pose 1': ((-0.641, -2.787, 6.753, -519.353, -62.001, 855.277), (-0.052, -2.830, 6.704, -516.074, -63.691, 833.717)),
    'Pose 2': ((0.311, -32.467, -1.797, -461.840, 487.470, 183.907), (-0.882, -27.754, -2.681, -450.918, -491.092, 168.206)),
}
# Tables 3-4 (Secs. 7.2-7.3), per station: its calibration, and the paper's rows (points, angle, t_x, t_y, t_z)
PAPER_TABLE_3: dict[str, tuple[Six, tuple[tuple[str, float, float, float, float], ...]]] = {
    'I': ((1.080, 0.837, -0.317, -634.112, 16.029, 1057.223),
          (('5,10,15,40,48', -0.578, -654.555, 15.526, 934.162), ('8,12,19,39,44', -0.524, -648.851, 39.923, 1063.521))),
    'II': ((0.831, 0.672, 4.701, -633.105, -35.049, 1053.015),
           (('6,13,18,25,37', 4.975, -634.835, -29.289, 990.971), ('4,15,20,27,48', 2.047, -575.648, -37.768, 1062.035))),
}
PAPER_TABLE_4: dict[str, tuple[Six, tuple[tuple[str, float, float, float, float], ...]]] = {
    'I': ((-0.931, -39.155, 1.314, 21.948, 31.988, 1034.709),
          (('7,19,6,21,31,42', -30.843, 138.861, 14.758, 883.234), ('7,13,4,22,37,47', -33.573, 133.137, 20.1, 957.999))),
    'II': ((0.345, 23.262, 0.504, -210.449, 18.132, 1195.758),
           (('7,19,8,22,37,44', 28.266, -99.024, 47.190, 1420.395), ('13,19,15,20,43,47', 27.275, -153.946, 45.356, 1311.451))),
}
# Tables 5, 7, 9: Landmark I's five points (the only grid coordinates the paper prints, mm) and the paper's estimates
TABLE_5_POINTS = ((500.0, 0.0, 200.0), (700.0, 70.0, 0.0), (500.0, 100.0, 200.0), (670.0, 0.0, 200.0), (700.0, 0.0, 200.0))
PAPER_TABLE_5_POINTS = ((500.089, -0.012, 200.039), (701.062, 70.362, -1.036), (500.087, 99.849, 200.039),
                        (670.978, 0.039, 199.963), (700.663, 0.020, 199.989))
PAPER_TABLE_9_POINTS = ((495.884, 3.501, 197.995), (704.152, 69.468, -1.348), (507.501, 98.997, 203.334),
                        (669.324, 0.190, 199.888))
# Tables 5-6: the interpolated station (R deg, T mm as printed: Calib., ICI)
PAPER_TABLE_5_POSE: tuple[Six, Six] = ((-0.083, 0.046, 0.079, 676.421, 14.203, -1076.164),
                                      (-0.083, 0.0172, 0.072, 606.801, 3.559, -1061.471))
PAPER_TABLE_6_POSE: tuple[Six, Six] = ((-4.829, -35.014, 7.938, -425.031, -64.124, 343.221),
                                      (-8.864, -29.633, 10.537, -429.434, -45.181, -337.075))
# Tables 7-8 (Sec. 7.5): (invariant, Calib., ICI)
PAPER_TABLE_7 = ((29.001, 28.984), (0.664, 0.676), (1.315, 1.309), (5.187, 4.988), (1.114, 1.109), (4.536, 4.363))
PAPER_TABLE_8 = ((-0.029, -0.023), (2.000, 2.051), (-0.017, -0.014), (-0.214, -0.210), (0.051, 0.041), (-0.305, -0.300))
INVARIANT_NAMES = ('J_123', 'K_123', 'J_124', 'K_124', 'J_125', 'K_125')
# Table 10 (Sec. 7.6, its model house, mm): per part (Calib., ICI)
PAPER_TABLE_10 = {
    'N = 3': (((515.875, 19.05, 0.0), (515.875, 28.575, 0.0), (563.5, 19.05, 0.0), (563.5, -31.75, -31.75)),
              ((515.884, 19.088, 0.0532), (515.871, 28.584, -0.140), (563.504, 19.085, -0.005), (563.489, -31.897, -31.662))),
    'N = 4': (((515.875, 19.05, 0.0), (515.875, 28.575, 0.0), (563.5, 19.05, 0.0), (563.5, -31.75, -31.75),
               (507.938, -12.7, 31.75)),
              ((515.971, 11.889, 3.267), (515.591, 20.120, -3.854), (559.544, 11.644, -3.282), (560.507, -33.378, -28.832),
               (508.842, -17.897, 34.472))),
}
# Table 11 (Sec. 7.7): the reference station (= Table 3's station I), and per observation set its station's
# (R_x, R_y, R_z), the paper's ICI R_z and the ratios (Calib., ICI) X_12, Y_12, X_13, Y_13, X_14 over Y_14
TABLE_11_REFERENCE: Six = PAPER_TABLE_3['I'][0]
PAPER_TABLE_11 = {
    'A': ((0.831, 0.672, 4.701), 5.005, ((1.0, 0.956), (0.3, 0.302), (-1.0, -0.942), (1.0, 0.998), (0.7, 0.683))),
    'B': ((1.146, 0.624, 21.009), 22.191, ((-1.3, -1.239), (0.3, 0.309), (0.7, 0.679), (0.3, 0.304), (-1.3, -1.234))),
}
RATIO_NAMES = ('X_12 / Y_14', 'Y_12 / Y_14', 'X_13 / Y_14', 'Y_13 / Y_14', 'X_14 / Y_14')
TABLE_11_PITCH_MM = 100.0  # Y_14 of both sets: the ratios are multiples of 0.1, as of a grid's pitch
TABLE_11_DEPTH_MM = 1055.0  # station II's distance (the paper prints no translation for it)

# Figure 5's four viewpoints around Landmark I (Secs. 7.4-7.6). The paper prints only the fourth's calibration
# (Table 5, its T with the opposite sign: with R ~ I that is the camera centre); the other three look at the
# grid's centre from (yaw about the grid's vertical Y, pitch above it, distance): the paper's Tables 1 and 3
# stations instead (two of them 65 mm apart) leave the structure undetermined, a row of Sec. 5.1 shows
TABLE_5_STATION: Six = (-0.083, 0.046, 0.079, -676.421, -14.203, 1076.164)
GRID_CENTRE_MM = (600.0, 0.0, 100.0)
FIGURE_5_VIEWPOINTS = ((-40.0, 5.0, 1050.0), (35.0, -5.0, 1200.0), (5.0, 30.0, 1150.0))
TABLES_1_3_STATIONS: tuple[Six, ...] = (PAPER_TABLE_1['Pose 1'][0], PAPER_TABLE_1['Pose 2'][0], PAPER_TABLE_3['II'][0])


# ------------------------------------------------------------------ scenes


def paper_pose(six: Sequence[float]) -> Pose:
    """World-to-camera (R, t) from the paper's (R_x, R_y, R_z) in degrees and t in mm.

    The paper does not say in which order its angles compose; R = Rz Ry Rx (extrinsic x, y, z) is used
    throughout, and at its stations' tilts of about 1 degree the order moves the angles by < 0.02 degrees.
    """
    return Rotation.from_euler('xyz', six[:3], degrees=True).as_matrix(), np.asarray(six[3:], dtype=float)


def paper_angles(R: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
    """(R_x, R_y, R_z) in degrees of a rotation, in :func:`paper_pose`'s order."""
    return Rotation.from_matrix(R).as_euler('xyz', degrees=True)


def six_of(R: NDArray[np.float64], t: NDArray[np.float64]) -> Six:  # noqa: N803
    return (*paper_angles(R), *t)  # type: ignore[return-value]


def landmark_one() -> NDArray[np.float64]:
    """Landmark I in the frame of Tables 1, 3, 5, 7, 9 and 11 (mm): Table 5's five points, then two grids.

    The grids: 5 x 5 points at 50 mm pitch, X 500-700 and Y -100-100, on the faces Z = 0 (the "ceiling"
    of Sec. 4.2) and Z = 200 (Table 5's points are on these faces: Z is 0 or 200).
    """
    paper = [tuple(p) for p in TABLE_5_POINTS]
    grid = [(x, y, z) for z in (0.0, 200.0) for y in np.arange(-100.0, 101.0, 50.0) for x in np.arange(500.0, 701.0, 50.0)]
    return np.array(paper + [p for p in grid if p not in paper])


def landmark_one_corner() -> NDArray[np.float64]:
    """Landmark I in the frame of Table 4 (Sec. 4.3): the corner edge of two orthogonal grids is the world Y axis.

    Points at 50 mm pitch, Y -100-100: on the Y axis (X = Z = 0), on the face Z = 0 (X -100-200: Table 4's
    station II looks at X ~ 230 mm, station I at X ~ -25 mm), on the face X = 0 (Z -150 to -50) and four off both
    faces (the "point in general position").
    """
    ys = np.arange(-100.0, 101.0, 50.0)
    axis = [(0.0, y, 0.0) for y in ys]
    face_z = [(x, y, 0.0) for y in ys for x in np.arange(-100.0, 201.0, 50.0) if x != 0]
    face_x = [(0.0, y, z) for y in ys for z in np.arange(-150.0, -49.0, 50.0)]
    general = [(100.0, -50.0, -100.0), (-50.0, 50.0, -100.0), (150.0, 50.0, -50.0), (50.0, -100.0, -150.0)]
    return np.array(axis + face_z + face_x + general)


def zooming_camera(rng: np.random.Generator) -> Intrinsics:
    """One view's intrinsics: fx 700-1100 px, fy / fx 0.95-1.05, principal point within 20 px of the centre, zero skew."""
    fx = rng.uniform(700.0, 1100.0)
    return Intrinsics(fx, fx * rng.uniform(0.95, 1.05), 319.5 + rng.uniform(-20, 20), 239.5 + rng.uniform(-20, 20))


@dataclass(frozen=True)
class Shot:
    """One synthetic image of a point list: noisy pixels, the noise-free ones, and the view's intrinsics."""

    pixels: NDArray[np.float64]
    true_pixels: NDArray[np.float64]
    intrinsics: Intrinsics

    def observations(self) -> dict[int, NDArray[np.float64]]:
        return dict(enumerate(self.pixels))


def photograph(rng: np.random.Generator, pose: Pose, world: NDArray[np.float64], sigma: float) -> Shot:
    """The image of every point of ``world`` by a new zooming camera at ``pose`` (ici_geometry.scene's tracker model)."""
    R, t = pose
    intrinsics = zooming_camera(rng)
    frame = observed_frame(0, R, t, intrinsics, np.arange(len(world), dtype=np.uint32), world, IMAGE_SIZE, sigma, rng)
    if len(frame.ids) != len(world):  # the scenes are designed to be seen whole: a miss is a bug in them
        raise RuntimeError(f'{len(world) - len(frame.ids)} of {len(world)} points fall outside the image')
    return Shot(frame.pixels, frame.true_pixels, intrinsics)


def relative_to_first(poses: Sequence[Pose]) -> list[Pose]:
    """Every pose with the first camera as the world frame (Sec. 6.2's gauge: P_1 = A [I | 0])."""
    R1, t1 = poses[0]
    return [(R @ R1.T, t - R @ R1.T @ t1) for R, t in poses]


def gibbs(R: NDArray[np.float64]) -> NDArray[np.float64]:  # noqa: N803
    """(a, b, c) of the Rodrigues (Cayley) matrix, as Tables 13 and 16 give rotations: tan(angle / 2) times the axis."""
    rotvec = Rotation.from_matrix(R).as_rotvec()
    angle = float(np.linalg.norm(rotvec))
    return rotvec * (math.tan(angle / 2) / angle if angle > 1e-12 else 0.5)


# ------------------------------------------------------------------ real data


@dataclass(frozen=True)
class RealSet:
    """A VGG set: its published points, and per view the ground-truth frame (pose, K, the hand-matched corners)."""

    name: str
    points: NDArray[np.float64]
    frames: list[SceneFrame]

    @property
    def size(self) -> float:
        """The scene's radius (largest distance of a point from the centroid): errors are given relative to it."""
        return float(np.linalg.norm(self.points - self.points.mean(axis=0), axis=1).max())

    def poses(self, views: Sequence[int]) -> list[Pose]:
        return [(self.frames[v].R, self.frames[v].t) for v in views]

    def observations(self, views: Sequence[int], ids: Sequence[int] | None = None) -> list[dict[int, NDArray[np.float64]]]:
        """Per view, point id -> corner; only ``ids`` if given."""
        wanted = None if ids is None else set(int(i) for i in ids)
        return [{int(i): p for i, p in zip(self.frames[v].ids, self.frames[v].pixels, strict=True)
                 if wanted is None or int(i) in wanted}
                for v in views]

    def common(self, views: Sequence[int]) -> NDArray[np.intp]:
        """The ids of the points every one of ``views`` sees."""
        seen = [set(self.frames[v].ids.tolist()) for v in views]
        return np.array(sorted(set.intersection(*seen)), dtype=np.intp)


@cache
def real_set(name: str) -> RealSet | None:
    """The VGG set as the project loads it (ici_msgs_shim.vgg), or None if the data are not there."""
    from ici_msgs_shim.vgg import load_vgg_set, vgg_frames

    directory = SHARED_DATA / name
    if not directory.is_dir():
        return None
    data = load_vgg_set(directory)
    return RealSet(name, data.points, vgg_frames(data))


def corner_rms(data: RealSet) -> float:
    """RMS distance (px) of the hand-matched corners from the projections of the published points by the given P."""
    residuals = np.concatenate([frame.pixels - frame.true_pixels for frame in data.frames])
    return float(np.sqrt(np.mean(np.sum(residuals**2, axis=1))))


def real_sets(context: Context) -> list[RealSet]:
    """The VGG sets that are there; in quick mode the model house only (the paper's own kind of data)."""
    names = VGG_SETS[:context.trials(len(VGG_SETS), 1)]
    return [s for s in (real_set(name) for name in names) if s is not None]


# ------------------------------------------------------------------ tallies and formatting

# exceptions ici's solvers should never raise (its contract: IciError, a ValueError, with a reason); when one does
# it is a bug, counted as one (the compiled five-point kernel divides by a vanishing quartic's leading coefficient)
OUTSIDE_CONTRACT = (ZeroDivisionError, FloatingPointError, np.linalg.LinAlgError)


@dataclass
class Tally:
    """One method's errors over trials (a row of metrics each) and its failures by kind (ici's IciError types)."""

    rows: list[tuple[float, ...]] = field(default_factory=list)
    failures: dict[str, int] = field(default_factory=dict)

    def run(self, solve: Callable[[], T]) -> T | None:
        """``solve()``, or None (counted by kind) when it raises one of ici's failures, or one of the exceptions outside
        ici's contract that a bug raises (counted as "bug: ..." and shown: a report that crashed would show nothing)."""
        try:
            return solve()
        except IciError as error:
            self.count(type(error).__name__)
        except OUTSIDE_CONTRACT as error:
            self.count(f'bug: {type(error).__name__}')
        return None

    def count(self, kind: str) -> None:
        self.failures[kind] = self.failures.get(kind, 0) + 1

    @property
    def trials(self) -> int:
        return len(self.rows) + sum(self.failures.values())

    def failed(self) -> str:
        total = sum(self.failures.values())
        kinds = ', '.join(f'{count} {kind}' for kind, count in sorted(self.failures.items()))
        return f'{total} ({kinds})' if total else '0'

    def spread(self, column: int, digits: int = 3) -> str:
        """Median / 90th percentile of one metric over the answered trials."""
        if not self.rows:
            return '-'
        values = np.array([row[column] for row in self.rows])
        return f'{np.median(values):.{digits}g} / {np.percentile(values, 90):.{digits}g}'

    def share(self, column: int, bound: float) -> str:
        """How many answered trials have this metric within ``bound``, of all trials."""
        within = sum(row[column] <= bound for row in self.rows)
        return f'{within} of {self.trials}'

    def median(self, column: int) -> float:
        return float(np.median([row[column] for row in self.rows])) if self.rows else float('nan')


def attempt(solve: Callable[[], T]) -> T | str:
    """``solve()``, or the name of the failure it raised (a table cell says so), as :meth:`Tally.run` counts them."""
    try:
        return solve()
    except IciError as error:
        return f'failed: {type(error).__name__}'
    except OUTSIDE_CONTRACT as error:
        return f'failed: bug: {type(error).__name__}'


def number(value: float, digits: int = 3) -> str:
    return f'{value:.{digits}f}'


def cells(values: Sequence[float] | str, count: int, digits: int = 3) -> list[str]:
    """``count`` formatted numbers, or the failure message and blanks."""
    if isinstance(values, str):
        return [values] + [''] * (count - 1)
    return [number(v, digits) for v in values]


def six_rows(columns: Sequence[Sequence[float] | str]) -> list[list[str]]:
    """The rows R_x .. t_z of Tables 1, 2, 5 and 6, one column per pose or method."""
    names = ('R_x (deg)', 'R_y (deg)', 'R_z (deg)', 't_x', 't_y', 't_z')
    formatted = [cells(c, 6) for c in columns]
    return [[name, *(column[row] for column in formatted)] for row, name in enumerate(names)]


def pose_errors(R, t, truth: Pose) -> tuple[float, float, float, float]:  # noqa: N803
    """(rotation error deg, centre error, largest |angle difference| deg, largest |t difference|): the paper's discrepancies."""
    R_true, t_true = truth
    centre = float(np.linalg.norm(R.T @ t - R_true.T @ t_true))
    angles = paper_angles(R) - paper_angles(R_true)
    return rotation_angle_deg(R, R_true), centre, float(np.abs(angles).max()), float(np.abs(t - t_true).max())


@dataclass(frozen=True)
class Part:
    """One experiment's Markdown and its line of the summary table at the top."""

    body: str
    glance: list[str]


# ------------------------------------------------------------------ Sec. 4.1: general pose (Tables 1-2)


def five_points(rng: np.random.Generator, world: NDArray[np.float64]) -> NDArray[np.intp]:
    """Five of the grid's points drawn at random, no three on a line: three collinear of five leave the pose undetermined."""
    while True:
        ids = rng.choice(len(world), 5, replace=False)
        if all(np.linalg.norm(np.cross(world[b] - world[a], world[c] - world[a])) > 1.0 for a, b, c in combinations(ids, 3)):
            return ids


def point_pickers(world: NDArray[np.float64]) -> dict[str, Callable[[np.random.Generator], NDArray[np.intp]]]:
    """The point sets of Secs. 4.1 and 5.2: Table 5's five (three of them on a line), five in general position, twenty."""
    return {"Table 5's five (3 on a line)": lambda rng: np.arange(5),
            'five of the grid (no 3 on a line)': lambda rng: five_points(rng, world),
            'twenty of the grid': lambda rng: rng.choice(len(world), 20, replace=False)}


def general_pose(context: Context) -> Part:
    """Sec. 4.1 / 7.1, Tables 1-2: the pose of a zooming camera from n known landmarks (LM on Eqs. 16, 38-39)."""
    context.progress('  Sec. 4.1 general pose (Tables 1-2)')
    world = landmark_one()
    rng = np.random.default_rng(context.seed + 41)
    columns: list[Sequence[float] | str] = []
    for calib, paper in PAPER_TABLE_1.values():
        columns.append(calib)
        for ids in (five_points(rng, world), rng.choice(len(world), 20, replace=False)):
            shot = photograph(rng, paper_pose(calib), world[ids], SIGMA_PX)
            estimate = attempt(lambda ids=ids, shot=shot: estimate_pose(world[ids], shot.pixels))
            columns.append(estimate if isinstance(estimate, str) else six_of(estimate.R, estimate.t))
        columns.append(paper)
    sample = table(['', *(f'{pose} {label}' for pose in PAPER_TABLE_1
                          for label in ('Calib.', 'ici (5 points)', 'ici (20 points)', "paper's ICI (5 points)"))],
                   six_rows(columns))
    spread_rows, tallies = general_pose_spread(context, rng, world)
    real, real_glance = general_pose_real(context)
    (five, nearest), (twenty, _) = (tallies[(name, 'Pose 1', SIGMA_PX)] for name in list(point_pickers(world))[1:])
    body = '\n\n'.join([
        '### Sec. 4.1, general pose (Tables 1 and 2)',
        'Landmark I at the two camera stations of Table 1 (their calibration values are the synthetic truth), five '
        'grid points drawn at random with no three on a line (the paper does not say which five it used), a new '
        'zooming camera per image (fx 700-1100 px, fy/fx 0.95-1.05, principal point within 20 px of the centre, '
        f'{IMAGE_SIZE[0]}x{IMAGE_SIZE[1]}), σ = {SIGMA_PX} px; every intrinsic unknown (`estimate_pose`, '
        '`fx fy u0 v0`), and twenty points drawn the same way. One draw, in Table 1\'s layout (t in mm; the paper\'s '
        'ICI column is from its real grid and images):',
        sample,
        f'Over {five.trials} draws per row (new points, noise and camera; errors are median / p90; "within" counts the '
        'trials inside the paper\'s own bound for Tables 1-2, "less than 2 degrees ... and 50 mm"; "ambiguous": five '
        'points with more than one exact solution, where ici keeps the squarest pixels; "nearest exact solution": '
        'the rotation error of the five-point solution closest to the truth, the one an optimiser started at the '
        'truth, as the paper\'s is, would find):',
        table(['points', 'pose', 'σ (px)', 'failures', 'rotation error (deg), median / p90', 'largest angle error (deg)',
               'largest t error (mm)', 'within 2 deg and 50 mm', 'ambiguous', 'nearest exact solution (deg)'], spread_rows),
        'Five points are the minimum for ten unknowns (Sec. 3.2), so the fit is exact whatever the noise, and a grid '
        '200 mm deep seen from 1 m gives a narrow field of view, where the perspective that tells the pose from the '
        f'zoom is faint: at {SIGMA_PX} px and Pose 1 the five-point pose is {five.median(0):.1f} degrees and '
        f'{five.median(3):.0f} mm off (medians), and even the exact solution nearest the truth is {nearest.median(0):.1f} '
        f'degrees off, so it is the conditioning, not ici\'s choice among solutions; twenty points give '
        f'{twenty.median(0):.1f} degrees and {twenty.median(3):.0f} mm. The paper\'s Table 1 misses by 1.5-1.7 degrees '
        'and 47 mm with five points, better than this noise allows unless its corners were far better than half a '
        'pixel, or its bounded search (Sec. 7: "solution search neighborhoods") kept the answer near the calibration. '
        'Table 5\'s five points, three of which lie on one line (X = 500, 670, 700 at Y = 0, Z = 200), do not '
        'determine a pose at all: ici refuses every draw.',
        real,
    ])
    glance = ['4.1 general pose', '1, 2', f'{five.median(0):.2f} deg, {five.median(3):.0f} mm (5 points, Pose 1, '
              f'σ {SIGMA_PX} px, median); 20 points: {twenty.median(0):.2f} deg', real_glance,
              'up to 1.7 deg, 47 mm (Table 1); 4.7 deg (Table 2)']
    return Part(body, glance)


def general_pose_spread(context: Context, rng: np.random.Generator, world) -> tuple[list[list[str]], dict]:
    """Rotation, angle and translation errors of estimate_pose at both Table 1 poses, per point set and noise level."""
    trials = context.trials(150, 3)
    pickers = point_pickers(world)
    settings = [(name, sigma) for name in pickers for sigma in (SIGMAS[:1] if name.startswith('Table') else SIGMAS)]
    rows, tallies = [], {}
    tick = context.counter('Sec. 4.1 draws', len(PAPER_TABLE_1) * len(settings) * trials)
    done = 0
    for name, sigma in settings:
        for pose_name, (calib, _) in PAPER_TABLE_1.items():
            truth = paper_pose(calib)
            tally, closest, ambiguous = Tally(), Tally(), 0
            for _ in range(trials):
                ids = pickers[name](rng)
                shot = photograph(rng, truth, world[ids], sigma)
                estimate = tally.run(lambda ids=ids, shot=shot: estimate_pose(world[ids], shot.pixels))
                if estimate is not None:
                    tally.rows.append(pose_errors(estimate.R, estimate.t, truth))
                    ambiguous += estimate.solutions > 1
                if len(ids) == 5:  # the exact solution nearest the truth: what a start at the truth would pick
                    solutions = closest.run(lambda ids=ids, shot=shot: solve_p5_zero_skew(world[ids], shot.pixels))
                    if solutions:
                        closest.rows.append((min(rotation_angle_deg(c.R, truth[0]) for c in solutions),))
                done += 1
                tick(done)
            tallies[(name, pose_name, sigma)] = (tally, closest)
            within = sum(row[2] <= 2.0 and row[3] <= 50.0 for row in tally.rows)
            rows.append([name, pose_name, sigma, tally.failed(), tally.spread(0), tally.spread(2), tally.spread(3),
                         f'{within} of {tally.trials}', ambiguous if len(ids) == 5 else '-', closest.spread(0)])
    return rows, tallies


def general_pose_real(context: Context) -> tuple[str, str]:
    """Table 2's layout on two views of the VGG model house (20 points), then every view of every set."""
    house = real_set('model_house')
    if house is None:
        return f'(The VGG data are not in {SHARED_DATA}: no real rows.)', '-'
    rng = np.random.default_rng(context.seed + 42)
    views = (0, len(house.frames) - 1)
    columns: list[Sequence[float] | str] = []
    for view in views:
        frame = house.frames[view]
        pick = np.sort(rng.choice(len(frame.ids), 20, replace=False))
        estimate = attempt(lambda frame=frame, pick=pick: estimate_pose(house.points[frame.ids[pick]], frame.pixels[pick]))
        whole = attempt(lambda frame=frame: estimate_pose(house.points[frame.ids], frame.pixels))
        columns += [six_of(frame.R, frame.t)] + [e if isinstance(e, str) else six_of(e.R, e.t) for e in (estimate, whole)]
    sample = table(['', *(f'view {v} {label}' for v in views for label in ('Calib.', 'ici (20 points)', 'ici (all points)'))],
                   six_rows(columns))
    paper = table(['', 'Pose 1 Calib.', 'Pose 1 ICI', 'Pose 2 Calib.', 'Pose 2 ICI'],
                  six_rows([c for pair in PAPER_TABLE_2.values() for c in pair]))
    rows, glance = [], '-'
    draws = context.trials(10, 1)
    for data in real_sets(context):
        for label, n in (('20', 20), ('all', None)):
            tally = Tally()
            for frame in data.frames:
                for _ in range(draws if n else 1):
                    pick = rng.choice(len(frame.ids), n, replace=False) if n else np.arange(len(frame.ids))
                    world = data.points[frame.ids[pick]]
                    estimate = tally.run(lambda world=world, pick=pick, frame=frame: estimate_pose(world, frame.pixels[pick]))
                    if estimate is not None:
                        distance = np.linalg.norm(frame.camera_center - world.mean(axis=0))
                        rotation, centre, _, _ = pose_errors(estimate.R, estimate.t, (frame.R, frame.t))
                        tally.rows.append((rotation, 100 * centre / distance))
            rows.append([data.name, len(data.frames), f'{corner_rms(data):.2f}', label, draws if n else 1, tally.failed(),
                         tally.spread(0), tally.spread(1), tally.share(0, 2.0)])
            if data.name == 'model_house' and n == 20:
                glance = f'{tally.median(0):.2f} deg (model_house, 20 points)'
    return '\n\n'.join([
        f'Real: the VGG model house (not the paper\'s), views {views[0]} and {views[1]}, 20 of the view\'s hand-matched '
        'corners drawn at random, and all of them; "Calib." is the data\'s P = K [R | t] decomposed; t is in the '
        'reconstruction\'s units, not mm; the world frame is the data\'s:',
        sample,
        "The paper's Table 2 (its model house, 20 points, mm), quoted:",
        paper,
        'Every view of every VGG set, against its P (rotation error, and camera-centre error in % of the distance to '
        'the points used):',
        table(['set', 'views', 'corners vs P, RMS (px)', 'points', 'draws per view', 'failures',
               'rotation error (deg), median / p90', 'centre error (%), median / p90', 'within 2 deg'], rows),
        'The paper\'s Table 2 does not meet its own "less than 2 degrees" at Pose 2 (R_y 4.7 degrees off) and prints '
        't_y = 487.470 against -491.092, apparently a sign slip. The VGG corners agree with the given P to a fraction '
        'of a pixel (the RMS column) and fill wide fields of view, which is why twenty of them do better here than '
        'twenty grid points do in the synthetic scene above.',
    ]), glance


# ------------------------------------------------------------------ Secs. 4.2 and 4.3: the special cases (Tables 3-4)


@dataclass(frozen=True)
class SpecialCase:
    """One of the paper's constrained motions: which table, which rotation, its closed form and its point layout."""

    section: str
    table_name: str
    motion: str  # estimate_pose's motion option
    axis: int  # the rotation's axis: 2 (Z, Sec. 4.2) or 1 (Y, Sec. 4.3)
    stations: dict[str, tuple[Six, tuple[tuple[str, float, float, float, float], ...]]]
    world: NDArray[np.float64]
    sample: Callable[[np.random.Generator, NDArray[np.float64]], NDArray[np.intp]]
    closed_form: Callable[[NDArray[np.float64], NDArray[np.float64]], Any]
    layout: str
    paper_bound: tuple[float, float]  # the worst discrepancy the paper states (deg, mm)

    @property
    def angle_name(self) -> str:
        return 'R_z' if self.axis == 2 else 'R_y'

    def angle(self, R: NDArray[np.float64]) -> float:  # noqa: N803
        """The rotation's angle about the axis, in degrees (R is a pure rotation about it)."""
        if self.axis == 2:
            return math.degrees(math.atan2(R[1, 0], R[0, 0]))
        return math.degrees(math.atan2(R[0, 2], R[0, 0]))

    def model_pose(self, calib: Six) -> Pose:
        """The station with the model's rotation only (the tilts about the other axes set to 0)."""
        angles = [0.0, 0.0, 0.0]
        angles[self.axis] = calib[self.axis]
        return paper_pose((*angles, *calib[3:]))


def ceiling_sample(rng: np.random.Generator, world: NDArray[np.float64]) -> NDArray[np.intp]:
    """Sec. 4.2's five points: three on the ceiling Z = 0 (not collinear) and two off it."""
    plane, off = np.flatnonzero(world[:, 2] == 0), np.flatnonzero(world[:, 2] != 0)
    while True:
        on = rng.choice(plane, 3, replace=False)
        edges = world[on[1:]] - world[on[0]]
        if abs(edges[0, 0] * edges[1, 1] - edges[0, 1] * edges[1, 0]) >= 2 * 50.0**2:  # at least half a grid square
            return np.concatenate([on, rng.choice(off, 2, replace=False)])


def corner_sample(rng: np.random.Generator, world: NDArray[np.float64]) -> NDArray[np.intp]:
    """Sec. 4.3's six points: two on the Y axis, two on Z = 0 (different X), one on X = 0, one in general position."""
    X, _, Z = world.T  # noqa: N806
    axis = np.flatnonzero((X == 0) & (Z == 0))
    face_z, face_x = np.flatnonzero((Z == 0) & (X != 0)), np.flatnonzero((X == 0) & (Z != 0))
    general = np.flatnonzero((X != 0) & (Z != 0))
    while True:
        pair = rng.choice(face_z, 2, replace=False)
        if X[pair[0]] != X[pair[1]]:  # Eq. 30's two lines in t_y must cross
            break
    return np.array([*rng.choice(axis, 2, replace=False), *pair, rng.choice(face_x), rng.choice(general)])


SPECIAL_CASES = (
    SpecialCase('4.2', 'Table 3', 'rotation_z', 2, PAPER_TABLE_3, landmark_one(), ceiling_sample, rotation_z_pose,
                'five points: three on the grid face Z = 0 (the "ceiling") and two on Z = 200 mm', (3.0, 60.0)),
    SpecialCase('4.3', 'Table 4', 'rotation_y', 1, PAPER_TABLE_4, landmark_one_corner(), corner_sample, rotation_y_pose,
                'six points: two on the Y axis (the grids\' common edge), two on Z = 0, one on X = 0 and one off both',
                (9.0, 225.0)),
)


def special_case(context: Context, case: SpecialCase) -> Part:
    """Secs. 4.2-4.3 / 7.2-7.3: the closed form (Eqs. 22-26 or 27-32) and estimate_pose's refinement of it."""
    context.progress(f'  Sec. {case.section} special case ({case.table_name})')
    rng = np.random.default_rng(context.seed + int(10 * float(case.section)))
    rows = []
    for station, (calib, paper_rows) in case.stations.items():
        tilts = ', '.join(f'{name} {calib[i]}' for i, name in enumerate(('R_x', 'R_y', 'R_z')) if i != case.axis)
        rows.append([station, '', f'Calib. (the paper\'s; {tilts})', *cells([calib[case.axis], *calib[3:]], 4)])
        for _ in range(2):  # two point sets per station, as the paper's
            ids = case.sample(rng, case.world)
            shot = photograph(rng, paper_pose(calib), case.world[ids], SIGMA_PX)
            label = ','.join(str(i + 1) for i in ids)
            for method, solve in case_methods(case, case.world[ids], shot.pixels):
                answer = attempt(solve)
                values = answer if isinstance(answer, str) else [case.angle(answer.R), *answer.t]
                rows.append([station, label, f'ici {method}', *cells(values, 4)])
        rows += [[station, points, "paper's ICI", *cells(values, 4)] for points, *values in paper_rows]
    spread_rows, tallies = special_case_spread(context, case, rng)
    headline = tallies[('I', True, 'refined')]
    bound = case.paper_bound
    body = '\n\n'.join([
        f'### Sec. {case.section}, special case: rotation about {case.angle_name[-1].upper()} only ({case.table_name})',
        f'Landmark I at the two stations of {case.table_name}, {case.layout}; zooming camera as above, σ = {SIGMA_PX} px. '
        f'The camera is the paper\'s station as calibrated, small tilts about the other two axes included ({case.table_name} '
        f'lists them; the model assumes 0). "closed form" is the paper\'s solution ({closed_form_name(case)}); "refined" is '
        f'`estimate_pose(motion=\'{case.motion}\')`, the closed form refined by LM on the invariants, every intrinsic '
        'unknown. Point numbers are ours (1-based rows of the scene), t in mm:',
        table(['station', 'points', '', case.angle_name, 't_x', 't_y', 't_z'], rows),
        f'Over {headline.trials} draws per row (new points, camera and noise), against the station\'s calibration values: '
        'the camera turned about the model\'s axis only, and the paper\'s tilted station. "within" counts the trials '
        f'inside the worst discrepancy the paper states ({bound[0]:g} degrees, {bound[1]:g} mm):',
        table(['station', 'camera', 'method', 'failures', f'{case.angle_name} error (deg), median / p90',
               'largest t error (mm), median / p90', 't_z error (mm), median / p90',
               f'within {bound[0]:g} deg and {bound[1]:g} mm'],
              spread_rows),
        special_case_comment(case, tallies),
    ])
    glance = [f'{case.section} special case', case.table_name[-1],
              f'{headline.median(0):.2f} deg, {headline.median(1):.0f} mm (refined, tilted station I, median)',
              'n/a (no such motion)',
              f'{"3 deg, 123 mm" if case.axis == 2 else "8.3 deg, 225 mm"} (its worst row)']
    return Part(body, glance)


def closed_form_name(case: SpecialCase) -> str:
    return 'Eqs. 23-26, `rotation_z_pose`' if case.axis == 2 else 'Eqs. 30-32, `rotation_y_pose`'


def case_methods(case: SpecialCase, world, pixels) -> list[tuple[str, Callable[[], Any]]]:
    return [('closed form', lambda: case.closed_form(world, pixels)),
            ('refined', lambda: estimate_pose(world, pixels, motion=case.motion))]


def special_case_spread(context: Context, case: SpecialCase, rng: np.random.Generator) -> tuple[list[list[str]], dict]:
    """|Δangle|, the largest |Δt| and |Δt_z| of both methods, for the model's camera and the paper's tilted one.

    Returns the rows and the tallies by (station, tilted, method).
    """
    trials = context.trials(150, 3)
    rows, tallies_by = [], {}
    tick = context.counter(f'Sec. {case.section} draws', 2 * 2 * trials)
    done = 0
    for station, (calib, _) in case.stations.items():
        for camera, truth in ((f'{case.angle_name} only (the model)', case.model_pose(calib)),
                              ("the paper's station (tilted)", paper_pose(calib))):
            tallies = {'closed form': Tally(), 'refined': Tally()}
            for _ in range(trials):
                ids = case.sample(rng, case.world)
                shot = photograph(rng, truth, case.world[ids], SIGMA_PX)
                for method, solve in case_methods(case, case.world[ids], shot.pixels):
                    answer = tallies[method].run(solve)
                    if answer is not None:
                        errors = np.abs(answer.t - np.asarray(calib[3:]))
                        tallies[method].rows.append((abs(case.angle(answer.R) - calib[case.axis]), float(errors.max()),
                                                     float(errors[2])))
                done += 1
                tick(done)
            for method, tally in tallies.items():
                within = sum(a <= case.paper_bound[0] and d <= case.paper_bound[1] for a, d, _ in tally.rows)
                rows.append([station, camera, method, tally.failed(), tally.spread(0), tally.spread(1), tally.spread(2),
                             f'{within} of {tally.trials}'])
                tallies_by[(station, camera.startswith('the paper'), method)] = tally
    return rows, tallies_by


def special_case_comment(case: SpecialCase, tallies: dict) -> str:
    """What the spread table says: closed form against refined, the model's camera against the paper's tilted one."""
    closed, refined = (tallies[('I', True, method)] for method in ('closed form', 'refined'))
    model = tallies[('I', False, 'refined')]
    measured = (f'At station I, tilted, the closed form is {closed.median(0):.2f} degrees and {closed.median(1):.0f} mm '
                f'off (medians; {sum(closed.failures.values())} of {closed.trials} refused), the refinement '
                f'{refined.median(0):.2f} degrees and {refined.median(1):.0f} mm (t_z {refined.median(2):.0f} mm); without '
                f'the tilt it is {model.median(0):.2f} degrees and {model.median(1):.0f} mm, so the tilts the model ignores '
                f'{"matter" if refined.median(0) > 1.5 * model.median(0) else "matter little beside the noise"} here. ')
    if case.axis == 2:
        return (measured + 'The closed form takes the angle from ratios of three ceiling points and t from two '
                'points off the ceiling; depth is the weak direction (the grid is seen face on, where a change of '
                'depth looks like a change of zoom: the paper\'s Sec. 8 point about t_z). The paper says "a maximum of '
                'about 3 degrees and 60 mm", but its own Table 3 has t_z = 934 against 1057 mm at station I (123 mm).')
    return (measured + 'Sec. 4.3 needs six points at special places and chains its ratios (t_y, then T_s and T_c, '
            'then t_x), so noise compounds, and the closed form often puts a point behind the camera (refused); '
            'refining on the invariants of the same six points uses them better. The paper\'s worst rows (8.3 '
            'degrees, 225 mm at t_z) are of this size. Its Table 4 caption says "R_z" for the R_y column, and station '
            'I\'s second t_y is cut to "20.1" in our copy.')


# ------------------------------------------------------------------ Sec. 5.1: structure from known motion (Tables 9-10)


def viewpoint(yaw: float, pitch: float, distance: float) -> Pose:
    """A camera ``distance`` mm from Landmark I's centre, ``yaw`` degrees round it and ``pitch`` above, looking at it.

    Image up is world -Y, as at the paper's stations (R ~ I there: the camera's y axis is the world's).
    """
    y, p = math.radians(yaw), math.radians(pitch)
    target = np.asarray(GRID_CENTRE_MM)
    centre = target + distance * np.array([math.sin(y) * math.cos(p), -math.sin(p), -math.cos(y) * math.cos(p)])
    R = look_at(centre, target, up=(0.0, -1.0, 0.0))
    return R, -R @ centre


def figure_5_poses() -> list[Pose]:
    """Figure 5's four stations: the three viewpoints, then Table 5's station (the one Secs. 5.2-5.3 find)."""
    return [*(viewpoint(*v) for v in FIGURE_5_VIEWPOINTS), paper_pose(TABLE_5_STATION)]


STRUCTURE_DRAWS = (30, 1)  # Sec. 5.1's draws per row (full, quick)


def structure_known_motion(context: Context) -> Part:
    """Sec. 5.1 / 7.6, Tables 9-10: triangulate_known_motion with every view's intrinsics unknown."""
    context.progress('  Sec. 5.1 structure from known motion (Tables 9-10)')
    world, poses = landmark_one(), figure_5_poses()[:3]
    rng = np.random.default_rng(context.seed + 51)
    shots = [photograph(rng, pose, world[:4], SIGMA_PX) for pose in poses]
    result = attempt(lambda: triangulate_known_motion(poses, [s.observations() for s in shots], sigma_px=SIGMA_PX))
    rows = [[i + 1, *cells(world[i], 3, 1), *point_cells(result, i), *cells(PAPER_TABLE_9_POINTS[i], 3)] for i in range(4)]
    spread_rows, headline, oracle, (close, _, close_draws) = structure_spread(context, rng, world, poses)
    same = abs(headline.median(0) - oracle.median(0)) <= 0.1 * oracle.median(0)
    real, real_glance = structure_real(context)
    body = '\n\n'.join([
        '### Sec. 5.1, structure from known motion (Tables 9 and 10)',
        'Landmark I from three of Figure 5\'s viewpoints (the paper does not print them: 1050-1200 mm from the grid\'s '
        'centre, 40 degrees left, 35 right and 30 above, each looking at it; their poses are known), the four points '
        f'of Table 9 (the first four of Table 5), a zooming camera per view, σ = {SIGMA_PX} px; '
        '`triangulate_known_motion` with every view\'s intrinsics unknown (mm):',
        table(['point', 'Calib. X', 'Y', 'Z', 'ici X', 'Y', 'Z', "paper's ICI X", 'Y', 'Z'], rows),
        f'Over {context.trials(*STRUCTURE_DRAWS)} draws per row (fewer at Tables 1 and 3\'s stations): the error of every '
        'point ici returned (mm); the same for the '
        'maximum-likelihood fit started at the truth (bench/structure.py\'s `ml_reference`: LM over the points and '
        'every view\'s intrinsics from the calibration values, which is how the paper fits, "solution search '
        'neighborhoods" around them); and the points ici left out (too little parallax, or not fitting):',
        table(['points', 'stations', 'σ (px)', 'ici failures (of draws)', 'ici point error (mm), median / p90',
               'ML from the truth (mm), median / p90', 'points left out'], spread_rows),
        f'Three views of four points are exactly determined (2N(n - 2) = 12 invariants for 3n = 12 unknowns, Sec. 5.1; '
        'with the intrinsics as unknowns: 24 pixels for 12 + 12): nothing averages the noise, and a grid 200 mm deep '
        'seen from 1.1 m has a narrow field of view, where a change of depth looks like a change of zoom (the '
        f'paper\'s Sec. 8 makes this point about t_z). At {SIGMA_PX} px the points are {headline.median(0):.0f} mm off '
        f'(median), and the fit started at the truth is {oracle.median(0):.0f} mm off: '
        + ('that is the information in the pixels, not a failure of ici\'s search. ' if same else
           'the two differ, so part of ici\'s error is its search. ')
        + 'The paper\'s Table 9 (1-7.5 mm) is far better than this noise allows, unless its corners were much better '
        'than half a pixel or its bounded search held the answer near the calibration values. With Tables 1 and 3\'s '
        f'stations (two of them {close_gap():.0f} mm apart) {sum(close.failures.values())} of {close_draws} draws are '
        f'refused and the points ici returns are {close.median(0):.0f} mm off (median): the structure is barely determined.',
        real,
    ])
    glance = ['5.1 structure, known motion', '9, 10', f'{headline.median(0):.0f} mm (N = 3, n = 4, median; ML from the truth '
              f'{oracle.median(0):.0f} mm)', real_glance, 'up to 7.5 mm (Table 9), 8 mm (Table 10)']
    return Part(body, glance)


def close_gap() -> float:
    """How far apart (mm) the nearest two of Tables 1 and 3's stations are: Table 1's Pose 1 and Table 3's station II."""
    (R1, t1), _, (R3, t3) = (paper_pose(s) for s in TABLES_1_3_STATIONS)  # noqa: N806
    return float(np.linalg.norm(R1.T @ t1 - R3.T @ t3))


def point_cells(result, index: int, digits: int = 3) -> list[str]:
    """A triangulated point's X, Y, Z, or why there is none."""
    if result is None or isinstance(result, str):
        return [result or 'failed', '', '']
    if index not in result:
        return [f'left out: {result.rejected.get(index, "?")}', '', '']
    return cells(result[index].position, 3, digits)


def structure_spread(context: Context, rng: np.random.Generator, world, poses) -> tuple[list[list[str]], Tally, Tally, tuple]:
    """ici's and the truth-started ML fit's point errors, per point set, noise level and set of stations.

    The ML fit is left out at Tables 1 and 3's stations: there it crawls for seconds along the valley of an
    undetermined problem, and ici's failures already say what the row is for.
    """
    trials, few = context.trials(*STRUCTURE_DRAWS), context.trials(10, 1)
    close = [paper_pose(s) for s in TABLES_1_3_STATIONS]
    settings = [("Table 9's four", 4, 0.5, poses, trials), ("Table 9's four", 4, 1.0, poses, trials),
                ("Table 5's five", 5, 0.5, poses, trials), ('20 of the grid', 20, 0.5, poses, trials),
                ('20 of the grid', 20, 1.0, poses, trials), ('20 of the grid', 20, 0.5, close, few)]
    ml_reference = bench_module('structure').ml_reference
    rows, tallies = [], []
    tick = context.counter('Sec. 5.1 draws', sum(setting[-1] for setting in settings))
    done = 0
    for label, n, sigma, stations, count in settings:
        tally, oracle, left_out = Tally(), Tally(), 0
        for _ in range(count):
            ids = np.arange(n) if n <= 5 else rng.choice(len(world), n, replace=False)
            shots = [photograph(rng, pose, world[ids], sigma) for pose in stations]
            obs = [s.observations() for s in shots]
            result = tally.run(lambda obs=obs, stations=stations: triangulate_known_motion(stations, obs, sigma_px=sigma))
            if result is not None:
                tally.rows += [(float(np.linalg.norm(result[i].position - world[ids[i]])),) for i in result]
                left_out += n - len(result)
            if stations is poses:
                start = [[s.intrinsics.fx, s.intrinsics.fy, s.intrinsics.u0, s.intrinsics.v0] for s in shots]
                fitted = ml_reference(stations, obs, start, dict(enumerate(world[ids])))
                oracle.rows += [(float(np.linalg.norm(fitted[i] - world[ids[i]])),) for i in fitted]
            done += 1
            tick(done)
        where = "Tables 1, 3's" if stations is close else "Figure 5's"
        rows.append([label, where, sigma, f'{tally.failed()} of {count}', tally.spread(0), oracle.spread(0), left_out])
        tallies.append((tally, oracle, count))
    return rows, tallies[0][0], tallies[0][1], tallies[-1]


def structure_real(context: Context) -> tuple[str, str]:
    """Table 10's two parts on the VGG model house, and on every set (point errors in % of the scene's radius)."""
    sets = real_sets(context)
    if not sets:
        return f'(The VGG data are not in {SHARED_DATA}: no real rows.)', '-'
    rng = np.random.default_rng(context.seed + 52)
    parts, rows, glance, small_draws, small_failed = [], [], '-', 0, 0
    draws = context.trials(5, 1)
    for data in sets:
        for views, n in ((3, 4), (4, 5), (3, None))[:context.trials(3, 2)]:  # quick: the paper's small cases only
            if views > len(data.frames):
                continue
            chosen = list(range(views))
            common = data.common(chosen)
            tally, left_out = Tally(), 0
            for draw in range(draws if n else 1):
                ids = np.sort(rng.choice(common, n, replace=False)) if n else common
                obs = data.observations(chosen, ids)
                result = tally.run(lambda obs=obs, chosen=chosen: triangulate_known_motion(data.poses(chosen), obs))
                if result is not None:
                    tally.rows += [(100 * float(np.linalg.norm(result[i].position - data.points[i])) / data.size,)
                                   for i in result]
                    left_out += len(ids) - len(result)
                if data.name == 'model_house' and n and draw == 0:
                    parts.append(structure_real_sample(data, views, ids, result))
            rows.append([data.name, views, n or f'all {len(common)}', draws if n else 1, tally.failed(), tally.spread(0),
                         left_out])
            if n:  # the paper's small cases, pooled over the sets: how many draws ici refused
                small_draws, small_failed = small_draws + draws, small_failed + sum(tally.failures.values())
            if data.name == 'model_house' and n == 4:
                glance = f'n = 4: {sum(tally.failures.values())} of {tally.trials} failed (model_house, N = 3)'
            if data.name == 'model_house' and n is None:
                glance += f'; all {len(common)} shared points: {tally.median(0):.0f} % of the scene radius'
    paper = [table(['point', 'Calib. X', 'Y', 'Z', 'ICI X', 'Y', 'Z'],
                   [[i + 1, *cells(c, 3), *cells(e, 3)] for i, (c, e) in enumerate(zip(*pair, strict=True))])
             for pair in PAPER_TABLE_10.values()]
    return '\n\n'.join([
        'Real: the VGG model house (not the paper\'s), the paper\'s two cases: the first three views with four points '
        'seen in all of them, and the first four with five (drawn at random); "Calib." is the published 3-D point, in '
        'the reconstruction\'s units:',
        *parts,
        "The paper's Table 10 (its model house, mm), quoted: N = 3 (its text says n = 3, which 2N(n - 2) >= 3n does not "
        'allow; the table shows four points), then N = 4, n = 5:',
        *paper,
        'Every VGG set here: point errors in % of the scene\'s radius, over draws of n points, and for all the points '
        'the first three views share:',
        table(['set', 'views', 'points', 'draws', 'failures', 'point error (% of radius), median / p90', 'points left out'],
              rows),
        f'Of the {small_draws} draws of four or five real points, ici refused {small_failed}: n = 4 '
        'from three views leaves no redundancy, and the model house\'s and merton1\'s views turn about nearly '
        'parallel axes (the data\'s README), close to critical for unknown, varying intrinsics. With every shared '
        'point the error is what those intrinsics leave undetermined (bench/structure.md compares ici with the ML '
        'reference over all views).',
    ]), glance


def structure_real_sample(data: RealSet, views: int, ids, result) -> str:
    rows = [[int(i), *cells(data.points[i], 3), *point_cells(result, int(i))] for i in ids]
    return f'N = {views}, n = {len(ids)}:\n\n' + table(['point', 'Calib. X', 'Y', 'Z', 'ici X', 'Y', 'Z'], rows)

# ------------------------------------------------------------------ Sec. 5.2: pose interpolation (Tables 5-6)


def pose_interpolation(context: Context) -> Part:
    """Sec. 5.2 / 7.4, Tables 5-6: the fourth station's pose from three known ones and unknown structure."""
    context.progress('  Sec. 5.2 3-D interpolation (Tables 5-6)')
    world, stations = landmark_one(), figure_5_poses()
    rng = np.random.default_rng(context.seed + 52)
    shots = [photograph(rng, pose, world[:5], SIGMA_PX) for pose in stations]
    obs = [s.observations() for s in shots]
    structure = attempt(lambda: triangulate_known_motion(stations[:3], obs[:3], sigma_px=SIGMA_PX))
    points = [[i + 1, *cells(world[i], 3, 1), *point_cells(structure, i), *cells(PAPER_TABLE_5_POINTS[i], 3)] for i in range(5)]
    columns: list[Sequence[float] | str] = [six_of(*stations[3])]
    for method in ('two_stage', 'joint'):
        answer = attempt(lambda method=method: interpolate_pose([*stations[:3], None], obs, method=method, sigma_px=SIGMA_PX))
        columns.append(answer if isinstance(answer, str) else six_of(answer.R, answer.t))
    columns += list(PAPER_TABLE_5_POSE)
    spread_rows, tallies = interpolation_spread(context, rng, world, stations)
    real, real_glance = interpolation_real(context)
    five, twenty = (tallies[name] for name in list(point_pickers(world))[1:])
    body = '\n\n'.join([
        '### Sec. 5.2, 3-D interpolation: the pose of a fourth station (Tables 5 and 6)',
        'Table 5\'s five points from Figure 5\'s four viewpoints: the three of Sec. 5.1 known, the fourth (Table 5\'s '
        'station, R ~ I at 1076 mm) to find, the structure unknown, every intrinsic unknown; '
        f'σ = {SIGMA_PX} px. First stage, the structure from the known three (Sec. 5.1), mm:',
        table(['point', 'Calib. X', 'Y', 'Z', 'ici X', 'Y', 'Z', "paper's ICI X", 'Y', 'Z'], points),
        'The fourth station: `interpolate_pose` with the paper\'s two stages (structure, then Sec. 4.1 pose) and '
        'ici\'s default joint fit of every unknown started from them (t in mm; the paper prints T with the opposite '
        'sign, apparently the camera centre, which with R ~ I is -t):',
        table(['', 'Calib.', 'ici two-stage', 'ici joint', "paper's Calib.", "paper's ICI"], six_rows(columns)),
        f'Over {five.trials} draws per row (rotation error, camera-centre error in mm):',
        table(['points', 'method', 'failures', 'rotation error (deg), median / p90', 'centre error (mm), median / p90',
               'largest t error (mm), median / p90'], spread_rows),
        'The pose rests on the triangulated structure, so it inherits Sec. 5.1\'s conditioning, and Table 5\'s five '
        'points have three on one line, which leaves the second stage (a five-point pose, Sec. 4.1) undetermined: '
        'whatever comes out of them is not a measurement. With five points in general position the joint fit is '
        f'{five.median(0):.1f} degrees and {five.median(1):.0f} mm off (medians), with twenty {twenty.median(0):.1f} '
        f'degrees and {twenty.median(1):.0f} mm. The paper\'s own Table 5 pose is 70 mm off in T although its '
        'structure is within 1 mm; that it gets a pose from the collinear five at all suggests its search was held '
        'near the calibration values.',
        real,
    ])
    glance = ['5.2 3-D interpolation', '5, 6', f'{five.median(0):.1f} deg, {five.median(1):.0f} mm (joint, 5 points, median); '
              f'Table 5\'s five: undetermined', real_glance, '0.03 deg, 70 mm (Table 5); 5.4 deg (Table 6)']
    return Part(body, glance)


def interpolation_spread(context: Context, rng: np.random.Generator, world, stations) -> tuple[list[list[str]], dict[str, Tally]]:
    """Both methods of interpolate_pose on each point set of :func:`point_pickers`: the joint fit's tallies by set."""
    trials = context.trials(20, 1)
    pickers = point_pickers(world)
    rows, joint = [], {}
    tick = context.counter('Sec. 5.2 draws', len(pickers) * trials)
    for index, (name, pick) in enumerate(pickers.items()):
        tallies = {'two_stage': Tally(), 'joint': Tally()}
        for trial in range(trials):
            ids = pick(rng)
            obs = [photograph(rng, pose, world[ids], SIGMA_PX).observations() for pose in stations]
            for method, tally in tallies.items():
                answer = tally.run(lambda obs=obs, method=method: interpolate_pose([*stations[:3], None], obs, method=method,
                                                                                 sigma_px=SIGMA_PX))
                if answer is not None:
                    rotation, centre, _, largest_t = pose_errors(answer.R, answer.t, stations[3])
                    tally.rows.append((rotation, centre, largest_t))
            tick(index * trials + trial + 1)
        rows += [[name, method, tally.failed(), tally.spread(0), tally.spread(1), tally.spread(2)]
                 for method, tally in tallies.items()]
        joint[name] = tallies['joint']
    return rows, joint


FOUR_VIEWS = [0, 1, 2, 3]  # Secs. 5.2-5.3 on the VGG sets: views 0-2 known, view 3 the station


def four_view_sets(context: Context) -> list[RealSet]:
    """The VGG sets with the four views Secs. 5.2 and 5.3 need."""
    return [s for s in real_sets(context) if len(s.frames) >= len(FOUR_VIEWS)]


def interpolation_real(context: Context) -> tuple[str, str]:
    """Table 6's layout on the VGG model house (views 0-2 known, view 3 found), and draws on the sets with 4+ views."""
    sets, chosen = four_view_sets(context), FOUR_VIEWS
    if not sets:
        return '(No VGG set with four views here: no real rows.)', '-'
    rng = np.random.default_rng(context.seed + 53)
    rows, sample, glance, house = [], '', '-', {}
    draws = context.trials(20, 1)
    for data in sets:
        known, truth, common = data.poses(chosen[:3]), data.poses([3])[0], data.common(chosen)
        for n in (5, None)[:context.trials(2, 1)]:  # quick: the paper's five points only
            tallies = {'two_stage': Tally(), 'joint': Tally()}
            for draw in range(draws if n else 1):
                ids = np.sort(rng.choice(common, n, replace=False)) if n else common
                obs = data.observations(chosen, ids)
                answers = {method: tally.run(lambda obs=obs, method=method: interpolate_pose([*known, None], obs, method=method))
                           for method, tally in tallies.items()}
                for method, answer in answers.items():
                    if answer is not None:
                        distance = np.linalg.norm(data.frames[3].camera_center - data.points[ids].mean(axis=0))
                        rotation, centre, _, _ = pose_errors(answer.R, answer.t, truth)
                        tallies[method].rows.append((rotation, 100 * centre / distance))
                if data.name == 'model_house' and n and draw == 0:
                    columns = [six_of(*truth)] + [six_of(a.R, a.t) if a is not None else 'failed' for a in answers.values()]
                    sample = table(['', 'Calib.', 'ici two-stage', 'ici joint'], six_rows(columns))
            for method, tally in tallies.items():
                rows.append([data.name, n or f'all {len(common)} seen in the 4 views', draws if n else 1, method, tally.failed(),
                             tally.spread(0), tally.spread(1)])
                if data.name == 'model_house' and method == 'joint':
                    house[n] = tally
                    glance = f'{tally.median(0):.1f} deg (model_house, n = 5, joint)' if n else \
                        f'{glance}; all shared points: {tally.median(0):.2f} deg'
    return '\n\n'.join([
        'Real: the VGG model house, views 0-2 known, view 3 found from five points seen in all four (drawn at random); '
        't in the reconstruction\'s units:',
        sample,
        "The paper's Table 6 (its model house, 5 points; T as printed), quoted:",
        table(['', 'Calib.', 'ICI'], six_rows(list(PAPER_TABLE_6_POSE))),
        'The sets with four or more views (view 3 found from views 0-2; centre error in % of the distance to the points):',
        table(['set', 'points', 'draws', 'method', 'failures', 'rotation error (deg), median / p90',
               'centre error (%), median / p90'], rows),
        interpolation_real_comment(house),
    ]), glance


def interpolation_real_comment(house: dict) -> str:
    """The model house's joint fits, five points against every shared one, and the paper's Table 6."""
    words = ''
    if 5 in house:
        five = house[5]
        words = (f'On the model house, five points from three known views fail in {sum(five.failures.values())} of '
                 f'{five.trials} draws (Sec. 5.1\'s problem: their structure is not determined)')
        words += (f', and every shared point puts view 3 within {house[None].median(0):.2f} degrees. ' if None in house else '. ')
    return words + ('The paper\'s Table 6 is 4-5 degrees off in two angles and prints t_z = 343 against -337 (a sign '
                    'slip again).')


# ------------------------------------------------------------------ Sec. 5.3: invariant interpolation (Tables 7-8)


def invariants_of(pixels: NDArray[np.float64]) -> list[float]:
    """J_123, K_123, J_124, K_124, J_125, K_125 of the first five points (Eq. 16), in Tables 7-8's order."""
    values = []
    for k in (2, 3, 4):  # J_12k = (u_1 - u_2) / (u_1 - u_k): base pair (1, k), the other point 2
        for axis in (0, 1):
            values.append(float(ratio_invariants(pixels[:, axis], 0, k, np.array([1]))[0]))
    return values


def predicted_invariants(image, ids: Sequence[int] = (0, 1, 2, 3, 4)) -> list[float]:
    """The same six from interpolate_invariants' prediction (its J and K of the points ``ids``)."""
    values = []
    for k in (2, 3, 4):
        values += [image.J(ids[0], ids[1], ids[k]), image.K(ids[0], ids[1], ids[k])]
    return values


def all_invariants(coordinates: NDArray[np.float64], bases: Sequence[tuple[int, int]]) -> NDArray[np.float64]:
    """Every J and K of one image (Eq. 16) with the given base pair per axis: n - 2 of each."""
    values = []
    for axis, (i, k) in enumerate(bases):
        others = np.setdiff1d(np.arange(len(coordinates)), [i, k])
        values.append(ratio_invariants(coordinates[:, axis], i, k, others))
    return np.concatenate(values)


def invariant_discrepancies(predicted, measured, truth) -> tuple[float, float, float]:
    """(largest |Δ| of the paper's six, of every invariant on well-chosen triplets, the same for the measured image).

    The rows are the same points in ``predicted`` (normalised or pixel coordinates: the invariants do not tell),
    ``measured`` and ``truth`` (pixels); the well-chosen base pair of each axis is ici's (the points with the smallest
    and largest true coordinate: Sec. 8's advice, denominators that span the image).
    """
    bases = [choose_base_pair(truth[:, axis]) for axis in (0, 1)]
    reference = all_invariants(truth, bases)
    return (float(np.max(np.abs(np.subtract(invariants_of(predicted), invariants_of(truth))))),
            float(np.max(np.abs(all_invariants(predicted, bases) - reference))),
            float(np.max(np.abs(all_invariants(measured, bases) - reference))))


INVARIANT_COLUMNS = ["largest error, the paper's six", 'largest error, well-chosen triplets', 'the same, measured',
                     'predicted position error (px)']


def invariant_interpolation(context: Context) -> Part:
    """Sec. 5.3 / 7.5, Tables 7-8: the invariants a station with a known pose would measure, from the other three."""
    context.progress('  Sec. 5.3 2-D interpolation (Tables 7-8)')
    world, stations = landmark_one(), figure_5_poses()
    rng = np.random.default_rng(context.seed + 53)
    shots = [photograph(rng, pose, world[:5], SIGMA_PX) for pose in stations]
    image = attempt(lambda: interpolate_invariants(stations, [*(s.observations() for s in shots[:3]), None], 3))
    predicted = image if isinstance(image, str) else predicted_invariants(image)
    truth, measured = invariants_of(shots[3].true_pixels), invariants_of(shots[3].pixels)
    ici_column = cells(predicted, 6)
    rows = [[name, number(truth[r]), number(measured[r]), ici_column[r], *cells(PAPER_TABLE_7[r], 2)]
            for r, name in enumerate(INVARIANT_NAMES)]
    spread_rows, headline = invariant_spread(context, rng, world, stations)
    real, real_glance = invariant_real(context)
    body = '\n\n'.join([
        '### Sec. 5.3, 2-D interpolation: the invariants of a station (Tables 7 and 8)',
        'The scene of Sec. 5.2, every pose known: `interpolate_invariants` predicts what Table 5\'s station would '
        'measure from the images of the other three (structure by Sec. 5.1, projected). "Calib." is the noise-free '
        f'invariant at the station, "measured" the one its own image (σ = {SIGMA_PX} px) gives:',
        table(['invariant', 'Calib.', 'measured', 'ici', "paper's Calib.", "paper's ICI"], rows),
        f'Over {headline.trials} draws per row: the largest discrepancy |ICI - Calib.| of the paper\'s six invariants; '
        'of every invariant with well-chosen triplets (per axis the two extreme points as the base pair, as ici '
        'fits them, Sec. 8\'s advice); the same for the station\'s own measured image (the noise of measuring them, '
        'for scale); and the predicted image positions, with the station\'s true K, against the noise-free ones:',
        table(['points', 'σ (px)', 'failures', *(f'{c}, median / p90' for c in INVARIANT_COLUMNS)], spread_rows),
        'An invariant is a ratio of pixel differences, and Table 5\'s points pair badly at this station: points 1 '
        'and 3 differ only in Y, so u_1 - u_3 (J_123\'s denominator) is nearly 0, and so is v_1 - v_4 (K_124\'s); '
        'those two are noise over noise in the measured image too. With well-chosen triplets the discrepancy is '
        f'{headline.median(1):.3f} (median), against {headline.median(2):.3f} for measuring the station\'s own image, '
        + ('as good as measuring it, ' if headline.median(1) <= 1.5 * headline.median(2) else 'worse than measuring it, ')
        + f'while the predicted positions are {headline.median(3):.1f} px off: the structure\'s error (Sec. 5.1) lies '
        'mostly along the depth-zoom ambiguity, which moves the image by a scale and a shift per axis, which the '
        'invariants do not see. The paper reports "less than 1" (Table 7: at most 0.2, on K_124).',
        real,
    ])
    glance = ['5.3 2-D interpolation', '7, 8', f'{headline.median(1):.3f} largest J, K error on well-chosen triplets (5 points, '
              f'median; {headline.median(3):.1f} px)', real_glance, 'at most 0.2 (Table 7), 0.05 (Table 8)']
    return Part(body, glance)


def invariant_spread(context: Context, rng: np.random.Generator, world, stations) -> tuple[list[list[str]], Tally]:
    trials = context.trials(40, 1)
    rows, headline = [], None
    tick = context.counter('Sec. 5.3 draws', 2 * len(SIGMAS) * trials)
    done = 0
    for label, n in (("Table 5's five", 5), ("Table 5's five and 15 more", 20)):
        for sigma in SIGMAS:
            tally = Tally()
            for _ in range(trials):
                ids = np.concatenate([np.arange(5), 5 + rng.choice(len(world) - 5, n - 5, replace=False)])
                shots = [photograph(rng, pose, world[ids], sigma) for pose in stations]
                image = tally.run(lambda shots=shots: interpolate_invariants(
                    stations, [*(s.observations() for s in shots[:3]), None], 3, intrinsics=shots[3].intrinsics))
                if image is not None and all(i in image.ids for i in range(5)):
                    kept = np.array(image.ids)
                    positions = np.linalg.norm(image.pixels - shots[3].true_pixels[kept], axis=1)
                    discrepancies = invariant_discrepancies(image.normalized, shots[3].pixels[kept], shots[3].true_pixels[kept])
                    tally.rows.append((*discrepancies, float(np.median(positions))))
                elif image is not None:
                    tally.count('a point left out')
                done += 1
                tick(done)
            rows.append([label, sigma, tally.failed(), *(tally.spread(c) for c in range(4))])
            if n == 5 and sigma == SIGMA_PX:
                headline = tally
    assert headline is not None
    return rows, headline


def invariant_real(context: Context) -> tuple[str, str]:
    """Table 8's layout on the VGG model house (view 3 predicted from 0-2), and the sets with four or more views."""
    sets, chosen = four_view_sets(context), FOUR_VIEWS
    if not sets:
        return '(No VGG set with four views here: no real rows.)', '-'
    rng = np.random.default_rng(context.seed + 54)
    rows, sample, glance = [], '', '-'
    for data in sets:
        frame, common = data.frames[3], data.common(chosen)
        for n, draws in ((5, context.trials(10, 1)), (None, 1))[:context.trials(2, 1)]:  # quick: five points only
            tally = Tally()
            for _ in range(draws):
                ids = np.sort(rng.choice(common, n, replace=False)) if n else common
                obs = data.observations(chosen, ids)
                image = tally.run(lambda obs=obs: interpolate_invariants(data.poses(chosen), [*obs[:3], None], 3,
                                                                         intrinsics=frame.intrinsics.K))
                if image is None or len(image.ids) < 5:
                    continue
                rows_in_frame = np.searchsorted(frame.ids, image.ids)
                calib, measured = frame.true_pixels[rows_in_frame], frame.pixels[rows_in_frame]
                positions = np.linalg.norm(image.pixels - calib, axis=1)
                tally.rows.append((*invariant_discrepancies(image.normalized, measured, calib), float(np.median(positions))))
                if data.name == 'model_house' and (n is None or not sample):
                    values = zip(invariants_of(calib), invariants_of(measured), invariants_of(image.normalized), strict=True)
                    sample = table(['invariant', 'Calib. (given P)', 'measured (corners)', 'ici'],
                                   [[name, *(number(v) for v in triple)]
                                    for name, triple in zip(INVARIANT_NAMES, values, strict=True)])
            rows.append([data.name, n or f'all {len(common)} shared', draws, tally.failed(),
                         *(tally.spread(c) for c in range(4))])
            if data.name == 'model_house':
                glance = f'{tally.median(1):.3f}, {tally.median(3):.1f} px (model_house, {n or "all shared"} points, median)'
    return '\n\n'.join([
        'Real: the VGG model house, view 3 predicted from views 0-2 (all the points the four views share, or five of '
        'them at random; the table shows the paper\'s six invariants of the first five predicted points); "Calib." '
        'projects the published points with the given P, "measured" is from the hand-matched corners:',
        sample or '(no draw was predicted)',
        "The paper's Table 8 (its model house), quoted:",
        table(['invariant', 'Calib.', 'ICI'], [[name, *cells(PAPER_TABLE_8[r], 2)] for r, name in enumerate(INVARIANT_NAMES)]),
        'The sets with four or more views (as above; positions against the projection of the published points, with '
        'the given K):',
        table(['set', 'points', 'draws', 'failures', *(f'{c}, median / p90' for c in INVARIANT_COLUMNS)], rows),
    ]), glance


# ------------------------------------------------------------------ Sec. 6.1: planar motion and structure (Table 11)


def table_11_points(ratios: Sequence[float]) -> NDArray[np.float64]:
    """The four ceiling points of an observation set from its Calib. ratios (X_12 .. X_14 over Y_14), Y_14 = the pitch.

    Point 1 at the origin for now: P_p = P_1 - (X_1p, Y_1p) (the paper's P_pq = P_p - P_q).
    """
    x12, y12, x13, y13, x14 = ratios
    offsets = np.array([[0.0, 0.0], [x12, y12], [x13, y13], [x14, 1.0]]) * TABLE_11_PITCH_MM
    return np.column_stack([-offsets, np.zeros(4)])


def centred_on(pose: Pose, points: NDArray[np.float64]) -> NDArray[np.float64]:
    """``points`` moved on the ceiling so that their centroid is where ``pose``'s optical axis meets Z = 0."""
    R, t = pose
    centre, axis = -R.T @ t, R[2]
    hit = centre - centre[2] / axis[2] * axis
    return points + (hit - points.mean(axis=0)) * np.array([1.0, 1.0, 0.0])


def facing(angles: Sequence[float], points: NDArray[np.float64]) -> Pose:
    """Station II of Table 11: its rotation, and t putting the points' centroid on the optical axis at TABLE_11_DEPTH_MM."""
    R, _ = paper_pose((*angles, 0.0, 0.0, 0.0))
    return R, np.array([0.0, 0.0, TABLE_11_DEPTH_MM]) - R @ points.mean(axis=0)


def table_11_ratios(result) -> list[float]:
    """X_12 .. X_14 over Y_14 of planar_motion_and_structure's points (point 1 at the origin: X_1p = -X_p)."""
    y14 = -result.points[3][1]
    return [-result.points[1][0] / y14, -result.points[1][1] / y14, -result.points[2][0] / y14,
            -result.points[2][1] / y14, -result.points[3][0] / y14]


@dataclass(frozen=True)
class PlanarSet:
    """One of Table 11's observation sets: the reference station, its station, the points, the station's R_z."""

    name: str
    reference: Pose
    station: Pose
    points: NDArray[np.float64]
    rz: float
    ratios: tuple[float, ...]


def planar_sets(tilted: bool) -> list[PlanarSet]:
    """Sets A and B at the paper's stations (``tilted``: with their R_x, R_y of about a degree, else 0)."""

    def keep(angles: Sequence[float]) -> tuple[float, float, float]:
        return (angles[0], angles[1], angles[2]) if tilted else (0.0, 0.0, angles[2])

    reference = paper_pose((*keep(TABLE_11_REFERENCE[:3]), *TABLE_11_REFERENCE[3:]))
    sets = []
    for name, (angles, _, ratios) in PAPER_TABLE_11.items():
        calib = tuple(c for c, _ in ratios)
        points = centred_on(reference, table_11_points(calib))
        station = paper_pose((*keep(angles), *PAPER_TABLE_3['II'][0][3:])) if name == 'A' else facing(keep(angles), points)
        sets.append(PlanarSet(name, reference, station, points, angles[2], calib))
    return sets


def planar_solve(planar: PlanarSet, rng: np.random.Generator, sigma: float):
    shots = [photograph(rng, pose, planar.points, sigma) for pose in (planar.reference, planar.station)]
    return planar_motion_and_structure([s.observations() for s in shots], reference_angle=math.radians(TABLE_11_REFERENCE[2]),
                                       sigma_px=max(sigma, 0.1))


def planar_pose_structure(context: Context) -> Part:
    """Sec. 6.1 / 7.7, Table 11: R_z of a station and the ceiling's structure (ratios), from two views of four points."""
    context.progress('  Sec. 6.1 planar motion and structure (Table 11)')
    rng = np.random.default_rng(context.seed + 61)
    rows = []
    for planar, (_, paper_rz, paper_ratios) in zip(planar_sets(tilted=True), PAPER_TABLE_11.values(), strict=True):
        result = attempt(lambda planar=planar: planar_solve(planar, rng, SIGMA_PX))
        values = result if isinstance(result, str) else [math.degrees(result.angles[1]), *table_11_ratios(result)]
        ici = cells(values, 6)
        calib = [planar.rz, *planar.ratios]
        paper = [paper_rz, *(p for _, p in paper_ratios)]
        rows += [[planar.name, name, number(calib[r]), ici[r], number(paper[r])]
                 for r, name in enumerate(('R_z (deg)', *RATIO_NAMES))]
    spread_rows, tilted = planar_spread(context, rng)
    headline = tilted['A']
    body = '\n\n'.join([
        '### Sec. 6.1, motion and structure from rotation about Z (Table 11)',
        'Four ceiling points (on Landmark I\'s face Z = 0) per observation set, built from Table 11\'s Calib. ratios '
        f'with Y_14 = {TABLE_11_PITCH_MM:g} mm and centred under the reference station; the reference station (Table 11\'s, '
        'R_z = -0.317 degrees, given) and station I (set A) or II (set B) at the paper\'s angles, tilts included '
        f'(station II\'s t is not printed: it faces the points from {TABLE_11_DEPTH_MM:g} mm); a zooming camera per '
        f'view, σ = {SIGMA_PX} px; `planar_motion_and_structure` (Eqs. 33-37, the reference angle given, the structure '
        'up to scale, hence the ratios):',
        table(['set', 'parameter', 'Calib.', 'ici', "paper's ICI"], rows),
        f'Over {headline.trials} draws per row (the error in R_z, in degrees, and the largest ratio error):',
        table(['set', 'camera', 'failures', 'R_z error (deg), median / p90', 'largest ratio error, median / p90'], spread_rows),
        'Two views of four points give 8 invariants for 6 unknowns (5 structure, 1 angle): the answer is barely '
        'over-determined and follows the noise. '
        + ' '.join(planar_against_paper(name, tally) for name, tally in tilted.items()),
    ])
    glance = ['6.1 planar motion + structure', '11',
              f'{headline.median(0):.2f} deg, ratios {headline.median(1):.3f} (set A, tilted, median)',
              'n/a (no ceiling view)', '0.3 / 1.2 deg, ratios 0.07']
    return Part(body, glance)


def planar_against_paper(name: str, tally: Tally) -> str:
    """Where the paper's miss for one observation set falls among these draws (tilted stations)."""
    _, paper_rz, ratios = PAPER_TABLE_11[name]
    angle = abs(paper_rz - PAPER_TABLE_11[name][0][2])
    ratio = max(abs(c - e) for c, e in ratios)
    p90 = [float(np.percentile([row[c] for row in tally.rows], 90)) if tally.rows else float('nan') for c in (0, 1)]
    where = ['within' if value <= bound else 'beyond' for value, bound in zip((angle, ratio), p90, strict=True)]
    verdict = f'both {where[0]}' if where[0] == where[1] else f'R_z {where[0]}, the ratio {where[1]}'
    return (f'Set {name}: the paper\'s misses ({angle:.2f} degrees, ratio {ratio:.3f}) are {verdict} the 90th '
            f'percentiles of these draws ({p90[0]:.2f} degrees, {p90[1]:.3f}).')


def planar_spread(context: Context, rng: np.random.Generator) -> tuple[list[list[str]], dict[str, Tally]]:
    """|ΔR_z| and the largest ratio error per set, for the model's cameras and the tilted ones (tallies of the latter)."""
    trials = context.trials(60, 2)
    rows, tilted_tallies = [], {}
    tick = context.counter('Sec. 6.1 draws', 4 * trials)
    done = 0
    for tilted, camera in ((False, 'R_z only (the model)'), (True, "the paper's stations (tilted)")):
        for planar in planar_sets(tilted):
            tally = Tally()
            for _ in range(trials):
                result = tally.run(lambda planar=planar: planar_solve(planar, rng, SIGMA_PX))
                if result is not None:
                    tally.rows.append((abs(math.degrees(result.angles[1]) - planar.rz),
                                       float(np.max(np.abs(np.subtract(table_11_ratios(result), planar.ratios))))))
                done += 1
                tick(done)
            rows.append([planar.name, camera, tally.failed(), tally.spread(0), tally.spread(1)])
            if tilted:
                tilted_tallies[planar.name] = tally
    return rows, tilted_tallies


# ------------------------------------------------------------------ Sec. 6.2: pose and structure (Tables 12-17)


def pose_and_structure_tables(truth_poses: Sequence[Pose], truth_points: NDArray[np.float64], result,
                              point_ids: Sequence[int]) -> list[str]:
    """Tables 12-14's layout: points (X/Z, Y/Z), rotations (Gibbs a, b, c) and t / t_z in the first camera's frame."""
    relative = relative_to_first(truth_poses)
    R1, t1 = truth_poses[0]
    camera_points = truth_points @ R1.T + t1
    estimated = relative_to_first(result.poses)
    points = [[k + 1, *cells(camera_points[k][:2] / camera_points[k][2], 2, 4),
               *cells(result.landmarks[pid].position[:2] / result.landmarks[pid].position[2], 2, 4)]
              for k, pid in enumerate(point_ids)]
    rotations = [[f'R_{v + 1}', *cells(gibbs(relative[v][0]), 3, 4), *cells(gibbs(estimated[v][0]), 3, 4)]
                 for v in range(1, len(relative))]
    translations = [[f't_{v + 1}', *cells(relative[v][1][:2] / relative[v][1][2], 2, 4),
                     *cells(estimated[v][1][:2] / estimated[v][1][2], 2, 4)] for v in range(1, len(relative))]
    return [table(['3-D point', 'Calib. X/Z', 'Y/Z', 'ici X/Z', 'Y/Z'], points),
            table(['rotation', 'Calib. a', 'b', 'c', 'ici a', 'b', 'c'], rotations),
            table(['translation', 'Calib. t_x/t_z', 't_y/t_z', 'ici t_x/t_z', 't_y/t_z'], translations)]


# (views, points, σ px, allow_minimal): the paper's minimum, then more views, then noise (bench/structure.py's scenes)
SEC_6_2_SETTINGS = ((8, 6, 0.0, True), (10, 6, 0.0, False), (12, 10, 0.5, False))


@dataclass
class Sec62Row:
    """One setting's outcomes: ici's failures by kind, the error of each reconstruction, and how many were right."""

    setting: tuple[int, int, float, bool]
    tally: Tally = field(default_factory=Tally)
    good: int = 0

    @property
    def bound(self) -> float:
        """Right: exact (1e-6 of the scene) without noise, within 2 % of it with (bench/structure.md's criterion)."""
        return 1e-6 if self.setting[2] == 0 else 0.02


def pose_structure(context: Context) -> Part:
    """Sec. 6.2 / 7.8, Tables 12-17: every pose and the structure from tracks alone, every intrinsic unknown."""
    context.progress('  Sec. 6.2 pose and structure (Tables 12-17)')
    structure_bench = bench_module('structure')
    counts = (context.trials(6, 1), context.trials(3, 0), context.trials(3, 0))
    outcomes, sample = [], None
    tick = context.counter('Sec. 6.2 scenes', sum(counts))
    for setting, count in zip(SEC_6_2_SETTINGS, counts, strict=True):
        views, points, sigma, minimal = setting
        row = Sec62Row(setting)
        for trial in range(count):
            scene = structure_bench.structure_scene(np.random.default_rng(5000 + trial), n_views=views, n_points=points,
                                                    sigma=sigma, general=True)
            result = row.tally.run(lambda scene=scene, trial=trial: pose_and_structure(
                scene.observations, rng=trial, allow_minimal=minimal, sigma_px=max(sigma, 0.5)))
            if result is not None:
                ids = sorted(result.landmarks)
                error = structure_bench.similarity_error(np.array([result.landmarks[i].position for i in ids]),
                                                         np.array([scene.points[i] for i in ids]))
                row.tally.rows.append((100 * error,))
                row.good += error < row.bound
                sample = sample or (scene, result)
            tick(sum(len(o.tally.rows) + sum(o.tally.failures.values()) for o in [*outcomes, row]))
        outcomes.append(row)
    rows = [[f'{v}{" (allow_minimal)" if m else ""}', n, s, o.tally.trials, o.good, o.tally.failed(), o.tally.spread(0)]
            for o in outcomes for v, n, s, m in [o.setting]]
    minimum = outcomes[0]
    body = '\n\n'.join([
        '### Sec. 6.2, pose and structure together (Tables 12-17)',
        'The paper\'s synthetic case (Sec. 7.8): random points seen by eight cameras from different points of view, '
        'every intrinsic varying (bench/structure.py\'s `structure_scene(general=True)`: six points in a 4 m box, '
        'cameras at 7-11 m within 60 degrees, rolled up to 30 degrees, fx 500-1200 px, aspect 0.9-1.1), no noise, '
        'as the paper\'s. The paper starts its optimisation at the truth plus 10 % noise; `pose_and_structure` starts '
        'from nothing (projective factorisation, metric upgrade from zero skew, joint refinement) and at exactly '
        'N = 8 refuses unless `allow_minimal` (used here). The first camera is the world frame, structure and t are up '
        'to scale, rotations are Gibbs vectors (a, b, c) = tan(angle / 2) x axis (the paper\'s "Rodriques matrix" '
        'parameters; it does not state their scale).',
        *pose_structure_sample(sample),
        'How often it works (scenes 5000, 5001, ... of bench/structure.py; error: the largest point error after a '
        'similarity alignment, in % of the scene; "right": exact to 1e-6 without noise, within 2 % with it):',
        table(['views', 'points', 'σ (px)', 'scenes', 'right', 'refused / failed', 'error (%), median / p90'], rows),
        f'At the paper\'s minimum (N = 8, n = 6) {minimum.good} of {minimum.tally.trials} scenes come out right here: '
        'the zero-skew equations only just determine the metric upgrade, and when the search finds more than one '
        'reconstruction that fits, ici refuses (Degenerate) rather than guess. The paper reports "exact results" from '
        f'a start near the truth; from no start, more views are what makes it reliable ({outcomes[1].good} of '
        f'{outcomes[1].tally.trials} right at N = 10; bench/structure.md counts more scenes than this section can afford).',
        pose_structure_real_note(),
        'The paper\'s Tables 15-17 (its own 8 images, 6 points) differ from its calibration by at most 0.0093 in '
        'X/Z, Y/Z (point 5), 0.0010 in the Gibbs parameters and 0.0138 in t_x/t_z (t_4).',
    ])
    glance = ['6.2 pose + structure', '12-17', f'{minimum.good} of {minimum.tally.trials} right at N = 8, n = 6 (σ = 0)',
              'not run (see the text)', 'exact (synthetic); 0.009 in X/Z, 0.014 in t/t_z (real)']
    return Part(body, glance)


def pose_structure_real_note() -> str:
    """Why no VGG set is run through Sec. 6.2 here (the counts are the data's, read in this run)."""
    sets = {name: real_set(name) for name in VGG_SETS}
    views = {name: len(data.frames) for name, data in sets.items() if data is not None}
    house = sets['model_house']
    shared = len(house.common(range(len(house.frames)))) if house is not None else 0
    counts = ', '.join(f'{name} {count}' for name, count in views.items())
    return (f'Real: no VGG set is run through Sec. 6.2 here. Their views: {counts}; N >= 8 is needed. The model '
            f'house has enough, but only {shared} points are seen in all of them and its views turn about nearly '
            'parallel axes (near-planar motion, critical for self-calibration): when this section was written, '
            '`pose_and_structure` refused it as ambiguous (several metric reconstructions fit it equally well), and '
            'took too long to be part of this report.')


def pose_structure_sample(sample) -> list[str]:
    """Tables 12-14's layout for the first reconstruction ici returned (it may be of a later setting)."""
    if sample is None:
        return ['No scene was reconstructed in this run; the counts below say why.']
    scene, result = sample
    ids = sorted(result.landmarks)[:6]
    views, points = len(scene.poses), len(scene.points)
    return [f'The first reconstruction of this run ({views} views, {points} points), against the truth:',
            *pose_and_structure_tables(scene.poses, np.array([scene.points[i] for i in ids]), result, ids)]


# ------------------------------------------------------------------ the section


EXPERIMENTS: tuple[Callable[[Context], Part], ...] = (
    general_pose,
    lambda context: special_case(context, SPECIAL_CASES[0]),
    lambda context: special_case(context, SPECIAL_CASES[1]),
    structure_known_motion,
    pose_interpolation,
    invariant_interpolation,
    planar_pose_structure,
    pose_structure,
)


def build(context: Context) -> str:
    """The paper's Sec. 7 in its order of methods (Secs. 4-6), with a summary table first."""
    parts = [experiment(context) for experiment in EXPERIMENTS]
    glance = table(['paper section', "paper's tables", 'ici, synthetic (this run)', 'ici, VGG data (this run)',
                    "the paper's own data (quoted)"], [part.glance for part in parts])
    intro = (
        'Every experiment of Werman, Banerjee, Dutta Roy and Qiu\'s Sec. 7, run with ici\'s code and shown in the '
        'paper\'s layout. The synthetic scenes are built from what the paper prints: its calibration grid ("Landmark I", '
        'in mm; Table 5 gives five of its points, the rest is a 50 mm grid around them) seen from the stations whose '
        'calibration values Tables 1, 3, 4, 5 and 11 list (and, for Figure 5\'s unprinted viewpoints, stations like '
        'them), with a new zooming camera in every view and Gaussian pixel noise; the "Calib." column is the truth. '
        'The real rows use the VGG sets (model_house, merton1, wadham), whose given P is the "Calib." column. The '
        'paper\'s own numbers come from its own grid and model house: they are quoted beside ours, as orders of '
        'magnitude, not as the same measurement. Failures are counted by the error type ici raises (a refusal is an '
        'answer, not a crash).'
    )
    bodies = [part.body for part in parts]
    if any('bug: ' in body for body in bodies):
        intro += (' Failures marked "bug:" are exceptions outside ici\'s error contract (it raises its IciError types '
                  'with a reason, never these): they are bugs in ici, counted here rather than crashing the report.')
    return '\n\n'.join([intro, glance, *bodies])
