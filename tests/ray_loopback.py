"""A local Ray head bound to loopback only, for tests: `with loopback_ray_cluster() as address: ...`.

`ray start --head --node-ip-address 127.0.0.1` alone is not enough: Ray replaces a loopback node
address by the machine's routable one (ray._private.services.resolve_ip_for_localhost) unless
RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, with which every Ray process listens on 127.0.0.1 only and no
other node can join. The driver (this process) needs the same setting to connect by 127.0.0.1.
The cluster is stopped by the ids of its own processes (never `ray stop`, which stops every Ray
cluster on the machine).
"""

import contextlib
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

LOOPBACK_ONLY = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(temp_dir: str) -> None:
    import psutil

    own = []
    for process in psutil.process_iter(["cmdline"]):
        if any(temp_dir in part for part in process.info["cmdline"] or []):
            own.append(process)
    for process in list(own):
        with contextlib.suppress(psutil.Error):
            own += process.children(recursive=True)
    for process in own:
        with contextlib.suppress(psutil.Error):
            process.terminate()
    _, alive = psutil.wait_procs(own, timeout=10)
    for process in alive:
        with contextlib.suppress(psutil.Error):
            process.kill()


@contextlib.contextmanager
def loopback_ray_cluster(num_cpus: int = 2):
    """Starts a Ray head on 127.0.0.1 and yields its address "127.0.0.1:PORT"; stops it after."""
    import ray._private.ray_constants as ray_constants

    port = _free_port()
    temp_dir = tempfile.mkdtemp(prefix="ray_", dir="/tmp")  # short: Ray's socket paths are limited
    ray = str(Path(sys.executable).with_name("ray"))
    env = {**os.environ, **LOOPBACK_ONLY}
    saved = {key: os.environ.get(key) for key in LOOPBACK_ONLY}
    saved_constant = ray_constants.ENABLE_RAY_CLUSTER
    try:
        subprocess.run([ray, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                        "--num-cpus", str(num_cpus), "--include-dashboard", "false", "--disable-usage-stats",
                        "--temp-dir", temp_dir], env=env, check=True, capture_output=True, timeout=120)
        os.environ.update(LOOPBACK_ONLY)
        ray_constants.ENABLE_RAY_CLUSTER = False  # read when this process resolves its own address
        yield f"127.0.0.1:{port}"
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved_constant
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        _stop(temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)
