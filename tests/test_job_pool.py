"""The job pool yields each job's result as it finishes, retries a job that raised or whose worker
died, and reports what still failed with its error; the same in this process, in local processes
and on Ray (a local head bound to loopback only)."""

import multiprocessing
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from hdlr.experiments.job_pool import JobResult, run_jobs


# Jobs (module level: the worker processes import them by name).
def square(x):
    return x * x


def fail_once(marker, x):
    """Raises on its first try (the marker file remembers it across processes)."""
    if not Path(marker).exists():
        Path(marker).write_text("tried")
        raise RuntimeError(f"first try of {x}")
    return x


def die_once(marker, x):
    """Its worker dies on the first try, without a word."""
    if not Path(marker).exists():
        Path(marker).write_text("tried")
        os._exit(3)
    return x


def always_die(code):
    os._exit(code)


def kill_self():
    os.kill(os.getpid(), signal.SIGKILL)


def always_fail(x):
    raise ValueError(f"bad {x}")


def slow(done, seconds):
    time.sleep(seconds)
    Path(done).write_text("done")
    return seconds


def call(name, *args):
    return JOBS[name](*args)


JOBS = {"square": square, "fail_once": fail_once, "die_once": die_once, "always_die": always_die,
        "kill_self": kill_self, "always_fail": always_fail, "slow": slow}


def _collect(jobs, **options):
    retries = []
    results = {r.key: r for r in run_jobs(call, jobs, on_retry=lambda *a: retries.append(a), **options)}
    return results, retries


def test_in_this_process_failures_are_retried_once_and_reported(tmp_path):
    jobs = {"a": ("square", 3), "b": ("fail_once", str(tmp_path / "b"), 7), "c": ("always_fail", 1)}
    results, retries = _collect(jobs, workers=1)
    assert results["a"] == JobResult("a", 9, None, 1)
    assert results["b"] == JobResult("b", 7, None, 2)
    assert results["c"] == JobResult("c", None, "ValueError: bad 1", 2) and not results["c"].ok
    assert sorted(retries) == [("b", "RuntimeError: first try of 7", 2), ("c", "ValueError: bad 1", 2)]
    results, _ = _collect({"c": ("always_fail", 2)}, attempts=3)
    assert results["c"].attempts == 3


def test_processes_retry_a_job_whose_worker_died(tmp_path):
    jobs = {0: ("square", 4), 1: ("fail_once", str(tmp_path / "f1"), 1), 2: ("die_once", str(tmp_path / "d2"), 2),
            3: ("always_die", 3), 4: ("kill_self",), 5: ("square", 5)}
    results, retries = _collect(jobs, workers=2)
    assert {k: r.value for k, r in results.items() if r.ok} == {0: 16, 1: 1, 2: 2, 5: 25}
    assert results[2].attempts == 2 and results[0].attempts == 1
    assert results[3].error == "WorkerDied: the worker process exited (3) while running the job"
    assert results[4].error == "WorkerDied: the worker process was killed by SIGKILL while running the job"
    assert results[3].attempts == results[4].attempts == 2
    assert sorted(key for key, _, _ in retries) == [1, 2, 3, 4]
    assert not multiprocessing.active_children()


def test_results_come_as_each_job_finishes_and_closing_stops_the_workers(tmp_path):
    done = tmp_path / "slow_done"
    results = run_jobs(call, {"slow": ("slow", str(done), 30.0), "fast": ("square", 2)}, workers=2)
    first = next(results)
    assert first.key == "fast" and first.value == 4 and not done.exists()
    results.close()  # a caller that stops early: the slow job's worker is stopped, not awaited
    assert not multiprocessing.active_children() and not done.exists()


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="attempts"):
        run_jobs(call, {}, attempts=0)
    with pytest.raises(ValueError, match="workers"):
        run_jobs(call, {}, workers=0)
    with pytest.raises(ValueError, match="never starts one"):
        run_jobs(call, {}, ray_address="local")


def test_ray_tasks_are_retried_the_same_way(tmp_path):
    import ray.cloudpickle
    from ray_loopback import loopback_ray_cluster

    # This test module is not importable on Ray's workers: send its jobs by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    jobs = {0: ("square", 4), 1: ("fail_once", str(tmp_path / "f1"), 1), 2: ("die_once", str(tmp_path / "d2"), 2),
            3: ("always_fail", 3)}
    try:
        with loopback_ray_cluster() as address:
            results, retries = _collect(jobs, ray_address=address)
            assert not ray.is_initialized()  # the pool connected, so it disconnected
    finally:
        ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    assert {k: r.value for k, r in results.items() if r.ok} == {0: 16, 1: 1, 2: 2}
    assert results[1].attempts == results[2].attempts == 2
    assert results[3].error == "ValueError: bad 3" and results[3].attempts == 2
    assert sorted(key for key, _, _ in retries) == [1, 2, 3]
