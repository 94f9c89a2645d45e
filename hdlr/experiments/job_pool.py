"""One job pool for the dataset generator and the campaign: here, in local processes, or as Ray tasks.

    for result in run_jobs(render, {chunk: (config, chunk) for chunk in todo}, workers=2):
        ...  # each result as soon as its job finishes, to be written at once

A job is a key and the arguments of `function`; the pool yields a `JobResult` per job as it
finishes (in the order they finish, not the order given). A job that raises, or whose worker
process or Ray task dies, is tried again up to `attempts` tries in all; a job that still fails is
yielded with the text of its last error, never dropped. The pool keeps no state between calls:
a caller resumes by leaving its finished keys out of `jobs`.

- workers == 1 without ray_address: in this process, one job after another.
- workers > 1: that many "spawn" processes (each starts clean: VTK / EGL state is not fork-safe),
  each running one job at a time, so a dead process is charged to exactly the job it ran.
- ray_address: Ray tasks (one CPU each) on the existing cluster there, or on the one this
  process is already connected to. The pool never starts a cluster.
"""

from __future__ import annotations

import multiprocessing
import signal
import traceback
from collections import deque
from collections.abc import Callable, Hashable, Iterator, Mapping
from dataclasses import dataclass
from multiprocessing.connection import wait


@dataclass(frozen=True)
class JobResult:
    """What became of one job: its value, or the error of its last try."""

    key: Hashable
    value: object = None
    # "<ExceptionType>: message" of the last failed try; None when the job succeeded.
    error: str | None = None
    # Tries made; more than one means the job was retried.
    attempts: int = 1

    @property
    def ok(self) -> bool:
        return self.error is None


def run_jobs(
    function: Callable,
    jobs: Mapping[Hashable, tuple],
    *,
    workers: int = 1,
    ray_address: str | None = None,
    attempts: int = 2,
    on_retry: Callable[[Hashable, str, int], None] | None = None,
) -> Iterator[JobResult]:
    """Runs `function(*jobs[key])` for every key and yields each JobResult as it finishes.

    `function` must be importable by name (a module-level function) when it runs in processes
    or on Ray. `on_retry(key, error, attempt)` is called before try `attempt` of a failed job.
    Closing the iterator early stops the workers.
    """
    if attempts < 1:
        raise ValueError(f"attempts must be >= 1, got {attempts}")
    if workers is None or workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    queue = deque((key, tuple(args), 1) for key, args in jobs.items())
    if ray_address is not None:
        if not ray_address or ray_address == "local":
            raise ValueError("ray_address must name an existing Ray cluster (host:port, ray://host:port or "
                             "auto); the pool never starts one (start one with `ray start --head ...`)")
        return _on_ray(function, queue, ray_address, attempts, on_retry)
    if workers == 1:
        return _in_this_process(function, queue, attempts, on_retry)
    return _in_processes(function, queue, workers, attempts, on_retry)


def error_text(error: BaseException) -> str:
    return f"{type(error).__name__}: {error}"


def _finish(queue, key, args, attempt, value, error, attempts, on_retry) -> JobResult | None:
    """The job's result, or None after queueing its next try."""
    if error is None:
        return JobResult(key, value, None, attempt)
    if attempt < attempts:
        if on_retry is not None:
            on_retry(key, error, attempt + 1)
        queue.append((key, args, attempt + 1))
        return None
    return JobResult(key, None, error, attempt)


def _in_this_process(function, queue, attempts, on_retry):
    while queue:
        key, args, attempt = queue.popleft()
        value, error = None, None
        try:
            value = function(*args)
        except Exception as exc:  # noqa: BLE001 - any failure of a job is retried and reported
            traceback.print_exc()
            error = error_text(exc)
        result = _finish(queue, key, args, attempt, value, error, attempts, on_retry)
        if result is not None:
            yield result


# ---------------------------------------------------------------- local processes


def _worker_main(connection) -> None:
    """A worker process: runs the jobs it receives, one at a time, until it receives None."""
    while True:
        try:
            message = connection.recv()
        except EOFError:  # the parent is gone
            return
        if message is None:
            return
        function, args = message
        try:
            reply = (function(*args), None)
        except Exception as exc:  # noqa: BLE001 - reported to the parent, which retries
            traceback.print_exc()
            reply = (None, error_text(exc))
        try:
            connection.send(reply)
        except Exception as exc:  # noqa: BLE001 - e.g. a result that cannot be pickled
            connection.send((None, f"the job's result could not be sent back: {error_text(exc)}"))


class _Worker:
    def __init__(self, context):
        self.connection, child = context.Pipe()
        self.process = context.Process(target=_worker_main, args=(child,), daemon=True,
                                       name="hdlr_job_worker")
        self.process.start()
        child.close()
        self.job = None  # (key, args, attempt) while busy

    def reply(self):
        """(value, error) of the finished job, or None while it runs. A worker that died
        (or closed its end) is reported with its exit code."""
        try:
            if self.connection.poll():
                return self.connection.recv()
        except (EOFError, OSError):
            pass
        else:
            if self.process.is_alive():
                return None
        self.process.join(1.0)
        code = self.process.exitcode
        how = f"was killed by {signal.Signals(-code).name}" if code is not None and code < 0 else f"exited ({code})"
        return None, f"WorkerDied: the worker process {how} while running the job"

    def stop(self, kill: bool) -> None:
        try:
            if kill:
                self.process.kill()
            else:
                self.connection.send(None)
        except (OSError, ValueError):
            pass
        self.process.join(5.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.connection.close()


def _in_processes(function, queue, workers, attempts, on_retry):
    context = multiprocessing.get_context("spawn")
    idle, busy = [], []
    try:
        while queue or busy:
            while queue and (idle or len(busy) < workers):
                worker = idle.pop() if idle else _Worker(context)
                job = queue.popleft()
                try:
                    worker.connection.send((function, job[1]))
                except OSError:  # it died while idle: not the job's fault, no try charged
                    queue.appendleft(job)
                    worker.stop(kill=True)
                    continue
                worker.job = job
                busy.append(worker)
            wait([w.connection for w in busy] + [w.process.sentinel for w in busy])
            for worker in list(busy):
                reply = worker.reply()
                if reply is None:
                    continue
                busy.remove(worker)
                (key, args, attempt), worker.job = worker.job, None
                if worker.process.is_alive():
                    idle.append(worker)
                else:
                    worker.stop(kill=True)
                value, error = reply
                result = _finish(queue, key, args, attempt, value, error, attempts, on_retry)
                if result is not None:
                    yield result
    finally:
        for worker in idle:
            worker.stop(kill=False)
        for worker in busy:
            worker.stop(kill=True)


# ---------------------------------------------------------------- Ray


def _on_ray(function, queue, ray_address, attempts, on_retry):
    import ray

    connected_here = not ray.is_initialized()
    if connected_here:
        ray.init(address=ray_address)
    # max_retries=0: the pool retries, the same way for raised errors and dead workers.
    task = ray.remote(num_cpus=1, max_retries=0)(function)
    pending = {}
    try:
        while queue or pending:
            while queue:
                key, args, attempt = queue.popleft()
                pending[task.remote(*args)] = (key, args, attempt)
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                key, args, attempt = pending.pop(ref)
                value, error = None, None
                try:
                    value = ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - RayTaskError wraps the job's exception
                    cause = getattr(exc, "cause", None)
                    error = error_text(cause if isinstance(cause, BaseException) else exc)
                result = _finish(queue, key, args, attempt, value, error, attempts, on_retry)
                if result is not None:
                    yield result
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        if connected_here:
            ray.shutdown()
