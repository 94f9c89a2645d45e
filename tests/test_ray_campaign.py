"""Two short real cases (oracle estimator, oracle odometry) of a campaign run as Ray tasks on an
existing cluster: a local Ray head bound to loopback only (tests/ray_loopback.py), reached by
127.0.0.1:PORT and stopped afterwards. While it runs, every socket of the cluster's processes and
of this driver listens on, and talks to, loopback addresses only (checked with `ss`)."""

import json
import os

import pytest

from hdlr.experiments import campaign as campaign_module
from hdlr.experiments.campaign import campaign, case_file
from hdlr.scenario import load_scenario

# Shortened like tests/test_run_command.py's SMALL, with the oracle odometry too.
SMALL = """
perception: {estimator: oracle, odometry: oracle}
sequencer:
  samples_per_look: 6
  settle_time_s: 0.6
  lateral_tolerance: 0.002
  depth_tolerance: 0.008
  final_hold_s: 1.0
"""


@pytest.fixture
def ray_address():
    pytest.importorskip("ray", reason="ray is not installed")
    from ray_loopback import RayStartError, loopback_ray_cluster

    cluster = loopback_ray_cluster(num_cpus=2)
    try:
        address = cluster.__enter__()
    except RayStartError as error:
        pytest.skip(f"a local Ray head could not start on 127.0.0.1: {error}")
    try:
        yield address
    finally:
        cluster.__exit__(None, None, None)


def _assert_loopback_only(sockets, when):
    assert sockets, f"{when}: no socket of the cluster found (the check would prove nothing)"
    beyond = [s for s in sockets if not s["loopback"]]
    assert not beyond, f"{when}: sockets beyond loopback: {beyond}"


def test_two_real_cases_run_on_a_loopback_ray_cluster(ray_address, tmp_path, monkeypatch):
    import ray
    from ray_loopback import cluster_sockets

    assert ray_address.startswith("127.0.0.1:")
    before = cluster_sockets(ray_address)
    _assert_loopback_only(before, "cluster started")
    assert any(s["state"] == "LISTEN" and s["local"] == ray_address for s in before), before
    during = []
    report = campaign_module._print_progress

    def progress(row, total):  # as each case comes back: the driver is connected, the tasks run
        during.append(cluster_sockets(ray_address))
        report(row, total)

    monkeypatch.setattr(campaign_module, "_print_progress", progress)
    rows, table, mean = campaign(load_scenario(data=SMALL), 2, 0, tmp_path, workers=1,
                                 ray_address=ray_address, progress=True)
    assert not ray.is_initialized()  # the pool connected, and disconnected
    assert len(during) == 2
    for i, sockets in enumerate(during):
        _assert_loopback_only(sockets, f"case {i + 1} finished")
    # The driver itself was connected while the cases ran: its sockets are among those checked.
    assert any(s["pid"] == os.getpid() for s in during[0]), during[0]

    assert [r["case"] for r in rows] == [1, 2] and mean["success"] == "2/2", table
    for row in rows:
        assert row["estimator"] == "oracle" and row["odometry"] == "oracle"
        assert row["phase"] == "done" and row["unsafe"] == 0 and row["unsafe_events"] == []
        assert row["sim_time_s"] > 10 and row["wall_time_s"] > 0 and "attempts" not in row
        assert json.loads(case_file(tmp_path, row["case"]).read_text()) == row
    assert rows[0]["slab_p_WO2"] != rows[1]["slab_p_WO2"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["unsafe"] == 0 and summary["failed_cases"] == []
