"""Learning landmarks beyond the map (ici_localizer.learning), without ROS.

Noise-free, every step is exact (the poses by Sec. 4.1, the window by its bundle adjustment), so the
learned landmarks must equal the truth to the solvers' tolerances: LM stops at a relative cost change
of 1e-10, which on exact data leaves errors of ~1e-8 m; we allow 1e-5 m on a 10 m scene.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import replace

import numpy as np
import pytest

from ici_geometry.scene import walk_sequence
from ici_geometry.least_squares import chi_square_quantile
from ici_localizer.adaptive import LEARNED_CHANGE_RUN, AdaptiveOptions, IntrinsicsTracker, localize_adaptive
from ici_localizer.frames import LocalizerSettings
from ici_localizer.learning import LandmarkLearner, LearningOptions, learn_from_frame
from ici_localizer.map_from_bag import localize_and_learn
from ici_localizer.structure import StructureProblem, StructureState, _Observations, fit_structure
from ici_msgs_shim import LandmarkMap


def walk(learner: LandmarkLearner, seq, frames: int):
    """The node's loop: localize against the survey plus what was learned, feed the learner."""
    survey = LandmarkMap.create('map', seq.landmark_ids[seq.mapped], seq.landmarks[seq.mapped])
    steps = localize_and_learn(seq.frames[:frames], survey, learner, LocalizerSettings(pixel_noise_px=0.5))
    return [outcome for _, outcome in steps]


def test_noise_free_walk_learns_the_true_landmarks_and_localizes_past_the_map() -> None:
    seq = walk_sequence(seed=3, n_frames=160, length_m=16.0, noise_px=0.0, mapped_until_m=6.0)
    learner = LandmarkLearner(LearningOptions(pixel_noise_px=0.5))
    outcomes = walk(learner, seq, 160)
    assert all(o.estimate is not None for o in outcomes), [o.reason for o in outcomes if o.estimate is None][:3]
    ids, points, covariances = learner.positions()
    assert len(ids) > 100
    truth = seq.landmarks[np.searchsorted(seq.landmark_ids, ids)]
    assert np.max(np.linalg.norm(points - truth, axis=1)) < 1e-5
    assert not np.isin(ids, seq.landmark_ids[seq.mapped]).any()  # surveyed landmarks are never relearned
    assert np.all(np.linalg.eigvalsh(covariances)[:, 0] >= -1e-15)
    last = outcomes[-1].estimate
    centre = seq.frames[159].camera_center
    assert seq.landmarks[np.isin(seq.landmark_ids, seq.frames[159].ids), 0].min() > 6.0  # no surveyed landmark in view
    assert np.linalg.norm(last.camera_center - centre) < 1e-5


def test_window_restarts_after_a_lost_frame_and_candidates_are_counted() -> None:
    seq = walk_sequence(seed=3, n_frames=160, length_m=16.0, noise_px=0.0, mapped_until_m=6.0)
    learner = LandmarkLearner(LearningOptions(pixel_noise_px=0.5))
    walk(learner, seq, 30)
    assert learner.counts['keyframes'] >= 4 and learner.candidates > 0
    learner.lost()
    assert learner.candidates == 0 and learner.counts['windows_restarted'] == 1
    assert learner.learned  # what was learned stays


def test_shared_uncertainty_adds_the_window_error_to_poses_from_learned_landmarks() -> None:
    seq = walk_sequence(seed=3, n_frames=160, length_m=16.0, noise_px=0.3, mapped_until_m=6.0)
    learner = LandmarkLearner(LearningOptions(pixel_noise_px=0.3))
    outcomes = walk(learner, seq, 80)
    estimate = outcomes[-1].estimate
    ids = learner.positions()[0]
    lifted = learner.shared_uncertainty(estimate, ids)
    added = lifted.covariance - estimate.covariance
    assert np.all(np.linalg.eigvalsh(added[:3, :3]) > 0) and not np.any(added[3:])
    assert learner.shared_uncertainty(estimate, np.array([1, 2], dtype=np.uint32)) is estimate  # no learned inlier
    totals = learner.total_covariances(ids)
    own = learner.positions()[2]
    assert np.all(np.linalg.eigvalsh(totals - own)[:, 0] > 0)


@pytest.mark.parametrize(('options', 'reason'), [
    ({'min_views': 1}, 'at least 2'),
    ({'max_sigma_m': 0.0}, 'must be positive'),
    ({'max_sigma_m': float('nan')}, 'must be positive'),
    ({'min_parallax_deg': 90.0}, r'in \[0, 90\)'),
    ({'window': 2, 'held_keyframes': 2}, 'must exceed held_keyframes'),
    ({'keyframe_distance_m': -1.0}, 'must be positive'),
])
def test_invalid_options_are_refused(options, reason) -> None:
    with pytest.raises(ValueError, match=reason):
        LandmarkLearner(LearningOptions(**options))


def test_held_points_stay_where_they_are_and_anchor_the_views() -> None:
    """Structure with every view's intrinsics free and some points held: the free ones come out exact."""
    seq = walk_sequence(seed=1, n_frames=40, length_m=4.0, noise_px=0.0)
    frames = seq.frames[:25:6]
    seen = np.unique(np.concatenate([f.ids for f in frames]), return_counts=True)
    ids = seen[0][seen[1] >= 3].tolist()
    index = {pid: i for i, pid in enumerate(ids)}
    view, point, pixel = [], [], []
    for v, f in enumerate(frames):
        for pid, uv in zip(f.ids.tolist(), f.pixels):
            if pid in index:
                view.append(v), point.append(index[pid]), pixel.append(uv)
    obs = _Observations(np.array(view), np.array(point), np.array(pixel), len(frames), len(ids))
    assert len(ids) > 40
    truth = seq.landmarks[np.searchsorted(seq.landmark_ids, ids)]
    held = np.arange(len(ids)) % 3 == 0
    start = truth + np.where(held[:, None], 0.0, 0.3)
    k = np.array([[f.intrinsics.fx * 1.05, f.intrinsics.fy, f.intrinsics.u0 + 3, f.intrinsics.v0, 0.0] for f in frames])
    problem = StructureProblem([f.R for f in frames], [f.t for f in frames], obs, estimate_k=True, held_points=held)
    fit = fit_structure(problem, StructureState(start, k))
    assert fit.converged
    np.testing.assert_array_equal(fit.state.points[held], truth[held])
    assert np.max(np.abs(fit.state.points[~held] - truth[~held])) < 1e-6
    assert np.max(np.abs(fit.state.k[:, 0] - [f.intrinsics.fx for f in frames])) < 1e-4


def still_walk(seed: int = 3, frames: int = 100, focal_range=(600.0, 600.0)):
    """The walk through a lens that holds still (or zooms over ``focal_range``), 0.5 px, mapped to 6 m."""
    return walk_sequence(seed=seed, n_frames=frames, length_m=frames / 10, noise_px=0.5, mapped_until_m=6.0,
                         focal_range=focal_range, focus_breathing=0.0, principal_jitter_px=0.0)


def test_a_still_segment_shares_its_intrinsics_and_a_zoom_inside_one_is_split() -> None:
    """Keyframes labelled with one segment share one (fx, fy, u0, v0) in the window. On a still lens the
    shared fit stands (its likelihood ratio against per-keyframe intrinsics is chi-square(4 (N - S)); at
    SHARING_FALSE_ALARM = 1e-3 per window, ~18 windows split by chance 0.02 times); through a 500-700 px
    zoom labelled as one segment (a change the running estimate missed) the windows split once their
    sharing keyframes span more zoom than a move along the optical axis can mimic on this near-planar
    facade (2 m of relief at 6-8 m): the first three windows (2-4 sharing keyframes, 1.7-5 % of zoom) cannot
    tell a zoom from a dolly and share, every later one splits."""
    survey_of = lambda seq: LandmarkMap.create('map', seq.landmark_ids[seq.mapped], seq.landmarks[seq.mapped])  # noqa: E731
    still = still_walk()
    learner = LandmarkLearner(LearningOptions(pixel_noise_px=0.5))
    list(localize_and_learn(still.frames, survey_of(still), learner, LocalizerSettings(pixel_noise_px=0.5), segment=0))
    assert learner.counts['windows_shared'] >= 10 and learner.counts['windows_split'] <= 1, dict(learner.counts)
    k = np.array([frame.k for frame in learner._window])
    assert np.ptp(k[learner.options.held_keyframes:, :4], axis=0).max() < 1e-9  # one lens past the held keyframes
    zoom = still_walk(focal_range=(500.0, 700.0))
    learner = LandmarkLearner(LearningOptions(pixel_noise_px=0.5))
    list(localize_and_learn(zoom.frames, survey_of(zoom), learner, LocalizerSettings(pixel_noise_px=0.5), segment=0))
    assert learner.counts['windows_shared'] <= 3 and learner.counts['windows_split'] >= 15, dict(learner.counts)


def test_past_the_map_a_still_lens_keeps_its_prior_and_a_zoom_there_is_caught() -> None:
    """The node's loop with intrinsics_mode adaptive: frames on learned landmarks are fitted under the still
    lens's prior (not fused), so past the map the poses are better than per frame and inside their
    covariances (d^2 below chi-square(3)'s 0.1 % family-wise limit over the frames); a 2 %-a-frame zoom
    starting past the map (no surveyed landmark in view) is a change within LEARNED_CHANGE_RUN + 2 frames,
    after which the frames are published per frame, still inside their covariances."""
    seq = still_walk(frames=110)
    zoom_from = 95
    centre = np.array([(640 - 1) / 2.0, (480 - 1) / 2.0])
    frames = [f if i < zoom_from else replace(f, pixels=centre + 1.02 ** (i - zoom_from + 1) * (f.pixels - centre))
              for i, f in enumerate(seq.frames)]
    survey = LandmarkMap.create('map', seq.landmark_ids[seq.mapped], seq.landmarks[seq.mapped])
    settings = LocalizerSettings(pixel_noise_px=0.5)
    results = {}
    for mode in ('per_frame', 'adaptive'):
        tracker = IntrinsicsTracker(AdaptiveOptions(mode=mode))
        learner = LandmarkLearner(LearningOptions(pixel_noise_px=0.5))
        rows = []
        for index, (frame, outcome) in enumerate(localize_and_learn(frames, survey, learner, settings, tracker=tracker)):
            estimate = outcome.estimate
            if estimate is None:
                rows.append((index, np.nan, np.nan))
                continue
            error = estimate.camera_center - frame.camera_center
            rows.append((index, float(np.linalg.norm(error)), float(error @ np.linalg.solve(estimate.covariance[:3, :3], error))))
        results[mode] = (np.array(rows), tracker)
    past = slice(75, zoom_from)  # x 7.5-9.5 m: learned landmarks in every inlier set
    adaptive, tracker = results['adaptive']
    per_frame, _ = results['per_frame']
    assert tracker.unfused >= zoom_from - 75
    assert np.all(np.isfinite(adaptive[past, 1]))
    assert np.median(adaptive[past, 1]) < np.median(per_frame[past, 1])
    limit = chi_square_quantile(1.0 - 1e-3 / len(frames), 3)
    assert np.nanmax(adaptive[:, 2]) < limit and np.nanmax(per_frame[:, 2]) < limit
    changes = [stamp for stamp in tracker.change_stamps if stamp >= frames[zoom_from].stamp_ns]
    assert changes and changes[0] <= frames[zoom_from + LEARNED_CHANGE_RUN + 2].stamp_ns, tracker.change_stamps


class _InlineExecutor(Executor):
    """Runs each task at submit: the learner takes the result in before observe returns."""

    def submit(self, fn, /, *args, **kwargs):
        future = Future()
        future.set_result(fn(*args, **kwargs))
        return future


def _walk_node_loop(learner: LandmarkLearner, seq, frames: int, drain: bool = True, at_frame=None):
    """The node's loop; ``drain``: wait for each background adjustment before the next frame (then it is the
    inline loop); ``at_frame(index)`` is called before each frame."""
    survey = LandmarkMap.create('map', seq.landmark_ids[seq.mapped], seq.landmarks[seq.mapped])
    settings, landmark_map, prior = LocalizerSettings(pixel_noise_px=0.3), survey, None
    tracker, rng = IntrinsicsTracker(AdaptiveOptions(mode='per_frame')), np.random.default_rng(0)
    for index, frame in enumerate(seq.frames[:frames]):
        if at_frame is not None:
            at_frame(index)
        outcome = localize_adaptive(frame.ids, frame.pixels, landmark_map, settings, tracker, rng, prior, frame.stamp_ns)
        prior = outcome.estimate
        if prior is None:
            learner.lost()
            continue
        prior = learn_from_frame(learner, prior, frame.ids, frame.pixels, landmark_map, survey)
        if drain:
            learner.collect(wait=True)
        if learner.changed:
            landmark_map, learner.changed = learner.landmark_map(survey), False


@pytest.mark.parametrize('executor', ['inline', 'thread', 'process'])
def test_window_adjustments_in_an_executor_learn_what_the_inline_ones_do(executor) -> None:
    """The executor gets a copy of the window and the learner takes its result back (collect): with every
    adjustment awaited, the learned landmarks, their covariances and the counts are the inline learner's,
    exactly (the same arithmetic on the same numbers; a process pool pickles floats exactly)."""
    seq = walk_sequence(seed=3, n_frames=160, length_m=16.0, noise_px=0.3, mapped_until_m=6.0)
    inline = LandmarkLearner(LearningOptions(pixel_noise_px=0.3))
    _walk_node_loop(inline, seq, 70)
    pools = {'inline': _InlineExecutor, 'thread': lambda: ThreadPoolExecutor(1),
             'process': lambda: ProcessPoolExecutor(1, mp_context=multiprocessing.get_context('spawn'))}
    with pools[executor]() as pool:
        background = LandmarkLearner(LearningOptions(pixel_noise_px=0.3), executor=pool)
        _walk_node_loop(background, seq, 70)
    ids, points, covariances = inline.positions()
    assert len(ids) > 20 and inline.counts['adjustments'] > 5
    got_ids, got_points, got_covariances = background.positions()
    np.testing.assert_array_equal(got_ids, ids)
    np.testing.assert_allclose(got_points, points, rtol=0, atol=0)
    np.testing.assert_allclose(got_covariances, covariances, rtol=0, atol=0)
    assert background.counts == inline.counts


class _LaggingExecutor(Executor):
    """Holds each task until ``finish()``: the node's worker, taking a few frames per adjustment, made repeatable."""

    def __init__(self) -> None:
        self.tasks = []

    def submit(self, fn, /, *args, **kwargs):
        future = Future()
        self.tasks.append((future, fn, args))
        return future

    def finish(self) -> None:
        for future, fn, args in self.tasks:
            future.set_result(fn(*args))
        self.tasks.clear()


def test_a_busy_executor_defers_the_next_window_and_its_result_arrives_with_a_later_frame() -> None:
    """Not awaited (the node's way), each adjustment finishing up to six frames after it started: keyframes
    taken meanwhile are counted as deferred, what the adjustments learn arrives with later frames, the track
    holds past the map, and the landmarks fit the truth as the inline learner's do (their largest error, the
    walk's drift at 0.3 px, within 1.5x). Longer lags lose this fast walk (0.1 m a frame) past the map: at 5
    and 8 frames the track was lost 2-3 times, which is why the node adjusts inline unless asked not to."""
    seq = walk_sequence(seed=3, n_frames=160, length_m=16.0, noise_px=0.3, mapped_until_m=6.0)

    def largest_error(learner):
        ids, points, _ = learner.positions()
        return len(ids), np.max(np.linalg.norm(points - seq.landmarks[np.searchsorted(seq.landmark_ids, ids)], axis=1))

    inline = LandmarkLearner(LearningOptions(pixel_noise_px=0.3))
    _walk_node_loop(inline, seq, 160)
    pool = _LaggingExecutor()
    learner = LandmarkLearner(LearningOptions(pixel_noise_px=0.3), executor=pool)
    _walk_node_loop(learner, seq, 160, drain=False, at_frame=lambda index: index % 6 == 0 and pool.finish())
    pool.finish()
    learner.collect(wait=True)
    assert learner.counts['adjustments_deferred'] >= 1 and learner.counts['adjustments'] >= 10
    assert learner.counts['windows_restarted'] == 0 and learner._pending is None  # never lost
    (count, error), (inline_count, inline_error) = largest_error(learner), largest_error(inline)
    assert count >= 0.8 * inline_count and error <= 1.5 * inline_error
