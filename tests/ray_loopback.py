"""A local Ray head bound to loopback only, for tests: `with loopback_ray_cluster() as address: ...`.

`ray start --head --node-ip-address 127.0.0.1` alone is not enough: Ray replaces a loopback node
address by the machine's routable one (ray._private.services.resolve_ip_for_localhost) unless
RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0, with which every Ray process listens on 127.0.0.1 only and no
other node can join. The driver (this process) needs the same setting to connect by 127.0.0.1.
The cluster is stopped by the ids of its own processes (never `ray stop`, which stops every Ray
cluster on the machine). `cluster_sockets(address)` lists the sockets of the cluster's processes
and of this process (from `ss`), for tests that check nothing listens or talks beyond loopback.
"""

import contextlib
import ipaddress
import os
import re
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

LOOPBACK_ONLY = {"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0", "RAY_USAGE_STATS_ENABLED": "0"}
_TEMP_DIRS = {}  # address -> the cluster's temp dir, which names its processes
# Ray 2.61 starts clusters with token authentication on by default (RAY_AUTH_MODE=token) and refuses
# a head without a token. The test clusters keep it on, with one random token per test process (the
# format of `ray get-auth-token --generate`) given to each head, its workers and this driver: one per
# process, because the driver's token loader keeps the first token it read.
_TOKEN = secrets.token_hex(32)


class RayStartError(RuntimeError):
    """`ray start --head` failed: no cluster to test with."""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cluster_processes(temp_dir: str) -> list:
    """The processes whose command line names the cluster's temp dir, and their children."""
    import psutil

    own = []
    for process in psutil.process_iter(["cmdline"]):
        with contextlib.suppress(psutil.Error):
            if any(temp_dir in part for part in process.info["cmdline"] or []):
                own.append(process)
    for process in list(own):
        with contextlib.suppress(psutil.Error):
            own += process.children(recursive=True)
    return own


def _address(text: str) -> tuple[str, bool]:
    """`ss`'s "host:port" with an IPv4-mapped IPv6 host ([::ffff:127.0.0.1]) written as IPv4,
    and whether the host is a loopback address ("*", every address, is not)."""
    host, port = text.rsplit(":", 1)
    try:
        ip = ipaddress.ip_address(host.strip("[]").split("%")[0])
    except ValueError:
        return text, False
    if getattr(ip, "ipv4_mapped", None) is not None:
        ip = ip.ipv4_mapped
    return (f"{ip}:{port}" if ip.version == 4 else f"[{ip}]:{port}"), ip.is_loopback


def cluster_sockets(address: str) -> list[dict]:
    """Every TCP/UDP socket (`ss -tuanpH`) of the cluster at `address` and of this process
    (the driver): {"pid", "process", "state", "local", "peer", "loopback"}, where loopback
    says that the local address, and the peer's unless it listens, are loopback addresses
    (IPv4-mapped ones count: an IPv6 socket bound to ::ffff:127.0.0.1 is reached by 127.0.0.1
    only)."""
    import psutil

    pids = {p.pid for p in _cluster_processes(_TEMP_DIRS[address])}
    pids.add(os.getpid())
    with contextlib.suppress(psutil.Error):
        pids |= {c.pid for c in psutil.Process().children(recursive=True)}
    listing = subprocess.run(["ss", "-tuanpH"], check=True, capture_output=True, text=True).stdout
    sockets = []
    for line in listing.splitlines():
        fields = line.split()
        if len(fields) < 7:
            continue  # no process shown: not one of ours
        users = " ".join(fields[6:])
        for name, pid in re.findall(r'\("([^"]*)",pid=(\d+)', users):
            if int(pid) in pids:
                (local, local_loopback), (peer, peer_loopback) = _address(fields[4]), _address(fields[5])
                listening = fields[1] in ("LISTEN", "UNCONN")
                sockets.append({"pid": int(pid), "process": name, "state": fields[1], "local": local,
                                "peer": peer, "loopback": local_loopback and (listening or peer_loopback)})
    return sockets


def _stop(temp_dir: str) -> None:
    import psutil

    own = _cluster_processes(temp_dir)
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
    settings = {**LOOPBACK_ONLY, "RAY_AUTH_TOKEN": _TOKEN}
    env = {**os.environ, **settings}
    saved = {key: os.environ.get(key) for key in settings}
    saved_constant = ray_constants.ENABLE_RAY_CLUSTER
    address = f"127.0.0.1:{port}"
    try:
        try:
            subprocess.run([ray, "start", "--head", "--node-ip-address", "127.0.0.1", "--port", str(port),
                            "--num-cpus", str(num_cpus), "--include-dashboard", "false", "--disable-usage-stats",
                            "--temp-dir", temp_dir], env=env, check=True, capture_output=True, text=True,
                           timeout=120)
        except (OSError, subprocess.SubprocessError) as error:
            details = getattr(error, "stderr", None) or ""
            raise RayStartError(f"ray start --head failed: {error} {details.strip()[-2000:]}") from error
        os.environ.update(settings)
        ray_constants.ENABLE_RAY_CLUSTER = False  # read when this process resolves its own address
        _TEMP_DIRS[address] = temp_dir
        yield address
    finally:
        _TEMP_DIRS.pop(address, None)
        ray_constants.ENABLE_RAY_CLUSTER = saved_constant
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        _stop(temp_dir)
        shutil.rmtree(temp_dir, ignore_errors=True)
