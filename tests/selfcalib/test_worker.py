"""The selfcalib node's job thread (ici_selfcalib.worker.LatestWorker): bounded queue, and a clean exit
when a job outlives the node's stop (a calibration still running when the process ends)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading
import time

from ici_selfcalib.worker import LatestWorker


def test_the_newest_jobs_win_and_each_runs_once() -> None:
    ran, gate = [], threading.Event()
    worker = LatestWorker(lambda payload: (gate.wait(5.0), ran.append(payload)), 'test_worker', capacity=2)
    worker.submit(0)
    time.sleep(0.1)  # job 0 is running, held by the gate
    assert [worker.submit(k) for k in (1, 2, 3)] == [False, False, True]  # 1 is pushed out by 3
    gate.set()
    assert worker.wait_idle(5.0)
    worker.stop()
    assert ran == [0, 2, 3] and worker.dropped == 1


def run(script: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-c', textwrap.dedent(script)], capture_output=True, text=True, timeout=60)


def test_a_job_that_outlives_its_stop_is_waited_for_at_exit() -> None:
    done = run("""
        import time
        from ici_selfcalib.worker import LatestWorker
        worker = LatestWorker(lambda _: (time.sleep(1.0), print('job finished', flush=True)), 'slow')
        worker.request(); time.sleep(0.1)
        worker.stop(timeout_s=0.05)
        print('main done', flush=True)
    """)
    assert done.returncode == 0 and done.stdout.split() == ['main', 'done', 'job', 'finished'], done


def test_a_job_still_running_after_the_wait_is_abandoned_with_a_line_and_exit_0() -> None:
    start = time.monotonic()
    done = run("""
        import time
        import ici_selfcalib.worker as w
        w.ABANDON_WAIT_S = 0.3
        worker = w.LatestWorker(lambda _: time.sleep(30.0), 'endless')
        worker.request(); time.sleep(0.1)
        worker.stop(timeout_s=0.05)
    """)
    assert done.returncode == 0 and 'endless: a job still running at exit is abandoned' in done.stderr, done
    assert time.monotonic() - start < 20.0
