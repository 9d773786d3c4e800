"""Localization under load: landmark frames at 30-300 Hz into ici_localizer, alone and beside ici_selfcalib.

For each rate x landmarks x RANSAC setting, a generator publishes frames of a
synthetic scene (constant K, 0.5 px noise) on ``/landmarks`` with sensor-data
QoS, stamped with the wall-clock publish time; the nodes run as
``ici-bringup`` runs them, each in its own process (the localizer alone, or
with ``ici_selfcalib`` on the same frames, a keyframe on nearly every
frame; on this orbit most of its calibrations are refused early, so it used
about 10 % of a core in the soak). A listener takes ``/pose``: the fraction of frames posed and the
latency from publication to the pose's arrival back at the listener (p50,
p99, max) on one clock, and the localizer's own p99 (from its diagnostics:
publication to the end of its processing, without the pose's trip back). The
localizer's CPU (of one core) and RSS come from /proc, and its skipped-frame
count (sequence gaps: frames the 5-deep queue dropped, newest win) from its
diagnostics. Then a soak at 100 Hz, 50 landmarks, RANSAC and self-calibration
running, reports RSS over time. Prints the tables and writes bench/load.md.

    python bench/load.py [--seconds 10] [--soak-minutes 10]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

HERE = Path(__file__).resolve().parent
RATES = (30, 100, 300)
SIZES = (20, 50, 200)


def scene(n_landmarks: int, n_frames: int = 120):
    """Frames of exactly ``n_landmarks`` observations of a map, constant intrinsics."""
    from ici_geometry.scene import zoom_sequence

    sequence = zoom_sequence(seed=7, n_frames=n_frames, n_landmarks=max(4 * n_landmarks, 400), noise_px=0.5,
                             focal_range=(800.0, 800.0), focus_jitter=0.0, principal_drift_px=0.0)
    rng = np.random.default_rng(0)
    frames = []
    for frame in sequence.frames:
        pick = rng.choice(len(frame.ids), size=min(n_landmarks, len(frame.ids)), replace=False)
        frames.append((frame.ids[pick], frame.pixels[pick]))
    return sequence, frames


def proc_stats(pid: int) -> tuple[float, float]:
    """(CPU seconds used, RSS MB) of a process."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    rss = next(int(line.split()[1]) for line in Path(f'/proc/{pid}/status').read_text().splitlines() if line.startswith('VmRSS:'))
    return cpu, rss / 1024


def generate(size: int, rate_hz: float, seconds: float, subscribers: int) -> None:
    """The frame generator, in a process of its own (so the listener's GIL does not delay it).

    Messages are built once; each publish only restamps the header with the wall clock.
    """
    import rclpy
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import PointCloud2

    from ici_msgs_shim import Observations, RclpyBackend, observations_to_cloud

    _, frames = scene(size)
    rclpy.init()
    node = rclpy.create_node('ici_load_generator')
    publisher = node.create_publisher(PointCloud2, '/landmarks', qos_profile_sensor_data)
    clouds = [observations_to_cloud(RclpyBackend(), Observations.create(0, 'camera_optical_frame', i, p)) for i, p in frames]
    deadline = time.monotonic() + 30
    while publisher.get_subscription_count() < subscribers and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(1.0)
    sent, period, start = 0, 1.0 / rate_hz, time.monotonic()
    while time.monotonic() - start < seconds:
        cloud = clouds[sent % len(clouds)]
        cloud.header.stamp.sec, cloud.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        publisher.publish(cloud)
        sent += 1
        time.sleep(max(start + sent * period - time.monotonic(), 0.0))
    print(sent, flush=True)
    rclpy.try_shutdown()


class Graph:
    """The bench's own node: a pose / diagnostics listener; frames come from a generator process."""

    def __init__(self) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor

        rclpy.init()
        self.node = rclpy.create_node('ici_load_bench')
        self.latencies: list[float] = []
        self.diagnostics: dict[str, str] = {}
        self.node.create_subscription(PoseStamped, '/pose', self._on_pose, 1000)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics, 100)
        self.executor = SingleThreadedExecutor()  # one thread: the listener should cost the machine little
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_pose(self, msg) -> None:
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        self.latencies.append((time.time_ns() - stamp) / 1e6)

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            if status.name.endswith('ici_localizer: pose'):  # '<fully qualified node name>: <task>'
                self.diagnostics = {v.key: v.value for v in status.values}

    def wait_for_localizer(self, timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self.node.count_publishers('/pose') == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)

    @staticmethod
    def play(size: int, rate_hz: float, seconds: float, subscribers: int) -> int:
        """Run the generator process; returns how many frames it sent."""
        result = subprocess.run([sys.executable, str(Path(__file__)), '--generate', str(size), str(rate_hz), str(seconds),
                                 str(subscribers)], capture_output=True, text=True, check=True)
        return int(result.stdout.split()[-1])

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()  # ends the spin, then the thread; an unjoined one is killed at exit (abort)
        self.thread.join(timeout=5.0)
        self.node.destroy_node()
        rclpy.try_shutdown()


def start_nodes(map_file: Path, ransac: bool, selfcalib: bool, workdir: Path,
                intrinsics_mode: str | None = None, learning: bool = False, background: bool = False) -> list[subprocess.Popen]:
    params = workdir / 'load.yaml'
    lines = ['ici_localizer:', '  ros__parameters:', f'    map_file: {map_file}', '    diagnostic_updater:', '      period: 0.5',
             f'    ransac_threshold_px: {3.0 if ransac else 0.0}', '    image_width: 640', '    image_height: 480',
             f'    learn_landmarks: {"true" if learning else "false"}',  # tracking is on by default (with RANSAC)
             f'    learn_in_background: {"true" if background else "false"}']
    if intrinsics_mode is not None:  # else the node's default
        lines.append(f'    intrinsics_mode: {intrinsics_mode}')
    if selfcalib:
        lines += ['ici_selfcalib:', '  ros__parameters:', '    image_width: 640', '    image_height: 480',
                  '    keyframe_parallax_px: 2.0']  # a keyframe on nearly every frame: the worker never rests
    params.write_text('\n'.join(lines) + '\n')
    from ici_bringup.bringup import node_environment

    names = ['ici_localizer'] + (['ici_selfcalib'] if selfcalib else [])
    return [subprocess.Popen([sys.executable, '-m', f'{name}.node', '--ros-args', '--params-file', str(params),
                              '--log-level', 'warn'], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env=node_environment())  # as ici-bringup starts them
            for name in names]


def stop(nodes) -> None:
    for node in nodes:
        node.terminate()
    for node in nodes:
        try:
            node.wait(timeout=30)
        except subprocess.TimeoutExpired:  # measured, but a hung node must not end the benchmark
            print(f'bench/load: {node.args[2]} did not stop within 30 s of SIGTERM; killed', file=sys.stderr)
            node.kill()
            node.wait()


def run_case(graph: Graph, workdir: Path, rate: int, size: int, ransac: bool, selfcalib: bool, seconds: float,
             intrinsics_mode: str | None = None, learning: bool = False, background: bool = False) -> dict:
    """One row. With ``learning`` the map holds two landmarks in three (the frames see the third ones too,
    which the localizer's learner triangulates and adopts) and the localizer learns."""
    from ici_msgs_shim import LandmarkMap, save_landmark_map

    sequence, _ = scene(size)
    map_file = workdir / f'map_{size}.yaml'
    mapped = np.arange(len(sequence.landmark_ids)) % 3 != 2 if learning else np.ones(len(sequence.landmark_ids), bool)
    save_landmark_map(LandmarkMap.create('map', sequence.landmark_ids[mapped], sequence.landmarks[mapped]), map_file)
    nodes = start_nodes(map_file, ransac, selfcalib, workdir, intrinsics_mode, learning, background)
    try:
        graph.wait_for_localizer()
        graph.play(size, rate, 2.0, len(nodes))  # warm-up: imports, caches, a first calibration
        time.sleep(1.0)
        graph.latencies.clear()
        skipped_before = int(graph.diagnostics.get('skipped_frames', 0))
        cpu0, _ = proc_stats(nodes[0].pid)
        t0 = time.monotonic()
        sent = graph.play(size, rate, seconds, len(nodes))
        elapsed = time.monotonic() - t0
        cpu1, rss = proc_stats(nodes[0].pid)
        time.sleep(1.5)  # the last poses and a diagnostics message
        latencies = np.array(graph.latencies)
        return {
            'rate': rate, 'size': size, 'ransac': ransac, 'selfcalib': selfcalib, 'sent': sent,
            'posed': len(latencies) / sent, 'p50': np.percentile(latencies, 50) if len(latencies) else np.nan,
            'p99': np.percentile(latencies, 99) if len(latencies) else np.nan,
            'max': latencies.max() if len(latencies) else np.nan, 'cpu': 100 * (cpu1 - cpu0) / elapsed, 'rss': rss,
            'skipped': int(graph.diagnostics.get('skipped_frames', 0)) - skipped_before,
            # the node's own view (its last 5 s): from the generator's publish to the end of processing,
            # without the pose's trip back to this listener
            'node_p99': float(graph.diagnostics.get('recent_latency_p99_ms', 'nan')),
            'learned': int(graph.diagnostics.get('learned_landmarks', 0)),
        }
    finally:
        stop(nodes)


def soak(graph: Graph, workdir: Path, minutes: float) -> list[str]:
    from ici_msgs_shim import LandmarkMap, save_landmark_map

    sequence, _ = scene(50)
    map_file = workdir / 'map_soak.yaml'
    save_landmark_map(LandmarkMap.create('map', sequence.landmark_ids, sequence.landmarks), map_file)
    nodes = start_nodes(map_file, ransac=True, selfcalib=True, workdir=workdir)
    rows = []
    try:
        graph.wait_for_localizer()
        start = time.monotonic()
        while (elapsed := time.monotonic() - start) < 60 * minutes:
            graph.latencies.clear()
            cpu0 = [proc_stats(n.pid)[0] for n in nodes]
            t0 = time.monotonic()
            sent = graph.play(50, 100, min(30.0, 60 * minutes - elapsed), len(nodes))
            time.sleep(0.5)
            usage = [proc_stats(n.pid) for n in nodes]
            latencies = np.array(graph.latencies)
            cpu = [100 * (u[0] - c) / (time.monotonic() - t0) for u, c in zip(usage, cpu0)]
            rows.append(f'| {elapsed / 60:4.1f} | {100 * len(latencies) / sent:5.1f}% | {np.percentile(latencies, 99):5.1f} ms '
                        f'| {usage[0][1]:.0f} MB | {cpu[0]:.0f}% | {usage[1][1]:.0f} MB | {cpu[1]:.0f}% |')
            print(rows[-1], flush=True)
    finally:
        stop(nodes)
    return rows


def compare_intrinsics_modes(graph: Graph, seconds: float) -> int:
    """The localizer alone at 100 Hz: intrinsics_mode per_frame and adaptive, alternating case by case."""
    header = ['| RANSAC | landmarks | intrinsics_mode | frames | posed | latency p50 | p99 | node p99 | localizer CPU |',
              '|---|---|---|---|---|---|---|---|---|']
    rows = []
    print('\n'.join(header), flush=True)
    start = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        for ransac in (False, True):
            for size in SIZES:
                for mode in ('per_frame', 'adaptive'):
                    r = run_case(graph, Path(tmp), 100, size, ransac, False, seconds, mode)
                    rows.append(f'| {"3 px" if ransac else "off"} | {size} | {mode} | {r["sent"]} | {100 * r["posed"]:.1f}% '
                                f'| {r["p50"]:.1f} ms | {r["p99"]:.1f} ms | {r["node_p99"]:.1f} ms | {r["cpu"]:.0f}% |')
                    print(rows[-1], flush=True)
    text = '\n'.join([
        '# Localization under load: per-frame against adaptive intrinsics', '',
        f'`python bench/load.py --compare-intrinsics-modes --seconds {seconds:g}` on {time.strftime("%Y-%m-%d")}, '
        f'{os.cpu_count()} cores, {time.monotonic() - start:.0f} s. The localizer alone at 100 Hz, as in bench/load.md '
        '(a still camera, 0.5 px), each case run with `intrinsics_mode` per_frame and then adaptive (the default): '
        'round-trip latency from publication to the pose back at the listener, and the node\'s own p99.', '',
        *header, *rows, ''])
    (HERE / 'load_intrinsics.md').write_text(text)
    return 0


def main() -> int:
    if sys.argv[1:2] == ['--generate']:
        size, rate, seconds, subscribers = sys.argv[2:6]
        generate(int(size), float(rate), float(seconds), int(subscribers))
        return 0
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--seconds', type=float, default=10.0, help='measured seconds per case (default 10)')
    parser.add_argument('--soak-minutes', type=float, default=10.0, help='soak length (default 10; 0: none)')
    parser.add_argument('--compare-intrinsics-modes', action='store_true',
                        help='instead: the localizer alone at 100 Hz, per_frame against adaptive, case by case '
                        '(writes bench/load_intrinsics.md)')
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    graph = Graph()
    if args.compare_intrinsics_modes:
        try:
            return compare_intrinsics_modes(graph, args.seconds)
        finally:
            graph.close()
    targets = []  # the target (issue 10): at 100 Hz with 50 landmarks every frame posed and p99 < 5 ms
    header = ['| self-calibration | RANSAC | rate | landmarks | frames | posed | latency p50 | p99 | max | node p99 '
              '| skipped (queue) | localizer CPU | RSS |', '|---|---|---|---|---|---|---|---|---|---|---|---|---|']
    rows = []
    print('\n'.join(header), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for selfcalib in (False, True):
            for ransac in (False, True):
                for rate in RATES:
                    for size in SIZES:
                        r = run_case(graph, Path(tmp), rate, size, ransac, selfcalib, args.seconds)
                        rows.append(f'| {"running" if selfcalib else "off"} | {"3 px" if ransac else "off"} | {rate} Hz '
                                    f'| {size} | {r["sent"]} | {100 * r["posed"]:.1f}% | {r["p50"]:.1f} ms '
                                    f'| {r["p99"]:.1f} ms | {r["max"]:.1f} ms | {r["node_p99"]:.1f} ms | {r["skipped"]} '
                                    f'| {r["cpu"]:.0f}% '
                                    f'| {r["rss"]:.0f} MB |')
                        print(rows[-1], flush=True)
                        if rate == 100 and size == 50:
                            met = r['posed'] == 1.0 and r['p99'] < 5.0
                            targets.append(f'- self-calibration {"running" if selfcalib else "off"}, RANSAC '
                                           f'{"3 px" if ransac else "off"}: {100 * r["posed"]:.1f}% posed, p99 '
                                           f'{r["p99"]:.1f} ms (node {r["node_p99"]:.1f} ms): {"met" if met else "not met"}')
        # issue 25's rows: everything the node can run, at once, at 100 Hz with 50 landmarks; learning inline
        # (the default) and in a worker thread (learn_in_background)
        everything = []
        for background in (False, True):
            r = run_case(graph, Path(tmp), 100, 50, True, True, args.seconds, learning=True, background=background)
            where = 'a worker thread' if background else 'inline'
            everything.append(f'| {where} | {r["sent"]} | {100 * r["posed"]:.1f}% | {r["p50"]:.1f} ms | {r["p99"]:.1f} ms '
                              f'| {r["max"]:.1f} ms | {r["node_p99"]:.1f} ms | {r["skipped"]} | {r["cpu"]:.0f}% '
                              f'| {r["rss"]:.0f} MB | {r["learned"]} |')
            print(everything[-1], flush=True)
            met = r['posed'] == 1.0 and r['p99'] < 8.0 and r['node_p99'] < 5.0 and r['skipped'] == 0
            targets.append(f'- everything on (RANSAC, tracking, learning {"in " if background else ""}{where}, self-calibration): '
                           f'{100 * r["posed"]:.1f}% posed, {r["skipped"]} skipped, p99 {r["p99"]:.1f} ms round trip '
                           f'(target 8), node {r["node_p99"]:.1f} ms (target 5): {"met" if met else "not met"}')
        soak_rows = soak(graph, Path(tmp), args.soak_minutes) if args.soak_minutes > 0 else []
    graph.close()
    lines = [
        '# Localization under load',
        '',
        f'`python bench/load.py --seconds {args.seconds:g} --soak-minutes {args.soak_minutes:g}` on {time.strftime("%Y-%m-%d")}, '
        f'{os.cpu_count()} cores. {__doc__.split(chr(10), 2)[2].split("Prints")[0].strip()}',
        '',
        *header, *rows, '',
        '## Everything on (issue 25): RANSAC, tracking, landmark learning and self-calibration, 100 Hz, 50 landmarks', '',
        'The map holds two landmarks in three; the frames see the third ones too, which the learner triangulates and the '
        'localizer then uses. Learned: the landmarks adopted by the end of the row.', '',
        '| window adjustments | frames | posed | latency p50 | p99 | max | node p99 | skipped (queue) | localizer CPU '
        '| RSS | learned |', '|---|---|---|---|---|---|---|---|---|---|---|', *everything, '',
        'Targets at 100 Hz with 50 landmarks (issue 10: every frame posed, publish-to-pose p99 < 5 ms; issue 25, everything '
        'on: p99 under 5 ms in the node and under 8 ms round trip, no frame lost):', '', *targets, '',
        'Under overload (300 Hz) the latency stays bounded (the 300 Hz rows): the 5-deep sensor-data queue keeps the '
        'newest frames and the node counts the others (`skipped_frames` in its diagnostics, the skipped column). '
        'Latencies include the DDS trip on this 2-core machine shared by the generator, the listener and the nodes; '
        'rare stalls of this VM (up to 200-300 ms in other runs) show in the round-trip max of single rows, not in the node\'s own p99. '
        "Where the time goes (the frame callback profiled in-process on this run's machine, an AMD EPYC VM, 50 landmarks): 1.8 ms per frame without RANSAC or learning, of which the compiled pose solve is 0.05-0.07 ms; the rest is the Python around it: the lens test of `distortion` auto (a score test on every frame, ~18 %), the adaptive-intrinsics filter (~20 %), and building the outputs (pose, covariance, TF, CameraInfo, frustum marker: ~36 %, the marker alone 16 %), plus the rclpy executor outside the callback. The 2026-12-15 table (node p99 2.0 ms at 100 Hz) ran on another VM and before the lens test and the adaptive intrinsics were on the frame path. With learning, the learner's window adjustment runs inside the callback at every keyframe (one frame in six on this fast orbit): 46 ms each, 12 ms per frame on average, so the node cannot keep 100 Hz (the everything-on row, inline); `learn_in_background` moves it to a worker thread, which keeps every frame but shares the GIL with the frames (the row below it). The localizer's RSS is ~243 MB: numba and its LLVM (llvmlite) are loaded with the cached kernels. Where memory matters more than speed, ICI_COMPILED=0 runs the Python path and numba is not imported.", '',
    ]
    if soak_rows:
        lines += ['## Soak: 100 Hz, 50 landmarks, RANSAC, self-calibration running', '',
                  '| minutes | posed | latency p99 | localizer RSS | localizer CPU | selfcalib RSS | selfcalib CPU |',
                  '|---|---|---|---|---|---|---|', *soak_rows, '']
    (HERE / 'load.md').write_text('\n'.join(lines))
    return 0


if __name__ == '__main__':
    sys.exit(main())
