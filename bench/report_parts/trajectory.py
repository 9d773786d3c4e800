"""The localizer on the synthetic zoom bag, frame by frame, against the bag's ground truth.

Each frame of ``bags/synthetic_zoom`` goes through :func:`ici_localizer.frames.localize_frame`,
the function the node calls, with the node's default settings (four unknown intrinsics per
frame, sigma 0.5 px in the bag, ``pixel_noise_px`` 0.5): the camera sweeps around the field while
zooming from fx 600 to 1100 px, and nothing tells the localizer.
"""

from __future__ import annotations

import numpy as np

from ici_geometry import rotation_angle_deg
from ici_localizer.frames import LocalizerSettings, localize_frame
from ici_msgs_shim import intrinsics_from_camera_info, load_landmark_map, observations_from_cloud, pose_from_pose_stamped
from ici_msgs_shim.bagio import read_messages
from report_parts.common import REPO, Context, figure, table

TITLE = 'The localizer on the synthetic zoom bag (trajectory against ground truth)'
BAG = REPO / 'bags' / 'synthetic_zoom'


def run() -> dict[str, np.ndarray]:
    """Per frame: true and estimated centre, rotation error, true and estimated fx, the centre's 1-sigma."""
    landmark_map = load_landmark_map(str(BAG) + '_map.yaml')
    truth = {s: (R, t) for _, _, m in read_messages(BAG, ['/ground_truth/pose']) for s, _, R, t in [pose_from_pose_stamped(m)]}
    focal = {s: k.fx for _, _, m in read_messages(BAG, ['/ground_truth/camera_info'])
             for s, _, k, _ in [intrinsics_from_camera_info(m)]}
    settings = LocalizerSettings(pixel_noise_px=0.5, image_size=(640, 480)).validate()
    rows = []
    for _, _, msg in read_messages(BAG, ['/landmarks']):
        observations = observations_from_cloud(msg)
        outcome = localize_frame(observations.ids, observations.pixels, landmark_map, settings)
        R_true, t_true = truth[observations.stamp_ns]  # noqa: N806
        centre_true = -R_true.T @ t_true
        estimate = outcome.estimate
        if estimate is None:
            rows.append((*centre_true, *(np.nan,) * 3, np.nan, focal[observations.stamp_ns], np.nan, np.nan, np.nan))
            continue
        covariance = estimate.covariance[:3, :3]
        error = estimate.camera_center - centre_true
        rows.append((*centre_true, *estimate.camera_center, rotation_angle_deg(estimate.R, R_true),
                     focal[observations.stamp_ns], estimate.fx, float(np.sqrt(np.trace(covariance))),
                     float(error @ np.linalg.solve(covariance, error))))
    data = np.array(rows)
    return {'true': data[:, 0:3], 'estimated': data[:, 3:6], 'rotation_deg': data[:, 6], 'fx_true': data[:, 7],
            'fx': data[:, 8], 'sigma': data[:, 9], 'd2': data[:, 10], 'points': landmark_map.points}


def build(context: Context) -> str:
    data = run()
    error = np.linalg.norm(data['estimated'] - data['true'], axis=1)
    frames = np.arange(len(error))
    posed = np.isfinite(error)

    def draw(fig) -> None:
        top = fig.add_subplot(1, 2, 1)
        top.scatter(data['points'][:, 0], data['points'][:, 1], s=2, color='0.7', label='landmarks')
        top.plot(data['estimated'][:, 0], data['estimated'][:, 1], 'o', ms=4, color='tab:orange', label='ici_localizer')
        top.plot(data['true'][:, 0], data['true'][:, 1], 'k-', lw=1.0, label='ground truth')
        top.set_xlabel('x (m)')
        top.set_ylabel('y (m)')
        top.set_aspect('equal')
        top.legend(fontsize=8)
        top.set_title('camera centres from above (map: z up, REP 103)', fontsize=9)
        side = fig.add_subplot(2, 2, 2)
        side.plot(frames, error, 'o-', ms=2, label='centre error')
        side.plot(frames, data['sigma'], '--', lw=1, label='sqrt(trace) of the published covariance')
        side.set_ylabel('m')
        side.legend(fontsize=7)
        side.set_title('centre error and its bound', fontsize=9)
        zoom = fig.add_subplot(2, 2, 4)
        zoom.plot(frames, data['fx_true'], 'k-', lw=1.5, label='true fx')
        zoom.plot(frames, data['fx'], 'o', ms=2, color='tab:orange', label='estimated fx')
        zoom.set_xlabel('frame')
        zoom.set_ylabel('px')
        zoom.legend(fontsize=7)
        zoom.set_title('the zoom, followed frame by frame', fontsize=9)

    focal_error = 100 * np.abs(data['fx'] - data['fx_true']) / data['fx_true']
    d2 = data['d2'][posed]
    summary = [
        [f'{posed.sum()} / {len(error)}', f'{np.median(error[posed]):.3f}', f'{np.max(error[posed]):.3f}',
         f'{np.median(data["rotation_deg"][posed]):.3f}', f'{np.max(data["rotation_deg"][posed]):.3f}',
         f'{np.median(focal_error[posed]):.2f}', f'{np.mean(d2):.2f}', f'{np.max(d2):.1f}'],
    ]
    return '\n'.join([
        __doc__.split('\n\n', 1)[1].strip(), '',
        figure(context, 'trajectory_synthetic_zoom', draw, size=(10.0, 4.5), alt='trajectory on the synthetic zoom bag'), '',
        table(['frames posed', 'median centre error (m)', 'max (m)', 'median rotation error (deg)', 'max (deg)',
               'median fx error (%)', 'mean d²', 'max d²'], summary), '',
        'The landmarks are 9-12 m away; a centre error of a few centimetres is a few tenths of a percent of the '
        'distance. d² is the centre error weighed by the published position covariance, e^T C^-1 e: if the '
        'covariance is right it is chi-square with 3 degrees of freedom, mean 3, and above 16.3 once in a '
        'thousand frames. The dashed line is the square root of the covariance\'s trace, a visual guide.',
    ])
