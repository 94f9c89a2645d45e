"""The pose network's shapes, its factory checks and that its ZebraPose loss can be minimised."""

import numpy as np
import pytest
import torch

from hdlr.perception.pose_network import PoseNetworkConfig, make_pose_network, zebrapose_loss

torch.set_num_threads(1)  # the machine is shared; more threads only wait for each other


def test_output_shapes_follow_the_config():
    torch.manual_seed(0)
    net = make_pose_network(PoseNetworkConfig(bits=10, crop_size=64, channels=[8, 16, 16, 32]))
    mask, code = net(torch.rand(2, 3, 64, 64))
    assert mask.shape == (2, 1, 32, 32) and code.shape == (2, 10, 32, 32)
    net4 = make_pose_network(PoseNetworkConfig(bits=10, crop_size=64, channels=[8, 16, 16, 32], output_stride=4))
    assert net4(torch.rand(1, 3, 64, 64))[1].shape == (1, 10, 16, 16)
    with pytest.raises(ValueError):
        make_pose_network(PoseNetworkConfig(crop_size=100))


def test_default_network_is_small():
    """Under 2 M parameters, one forward of a 128 px crop giving finite maps. Its time is a benchmark's
    (benchmarks/bench_perception.py, the `pose_net_*` stages of a look), not a timed assert: on a
    loaded machine (a campaign beside the suite) the best of four forwards took 117 ms."""
    net = make_pose_network().eval()
    assert sum(p.numel() for p in net.parameters()) < 2_000_000
    with torch.no_grad():
        out = net(torch.rand(1, 3, 128, 128))
    outputs = out if isinstance(out, (tuple, list)) else (out,)
    assert outputs and all(torch.isfinite(o).all() for o in outputs)


def test_loss_weights_and_learning():
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = make_pose_network(PoseNetworkConfig(bits=10, crop_size=32, channels=[8, 16, 16, 16]))
    image = torch.rand(4, 3, 32, 32)
    mask = torch.from_numpy((rng.random((4, 1, 16, 16)) > 0.5).astype(np.float32))
    bits = torch.from_numpy((rng.random((4, 10, 16, 16)) > 0.5).astype(np.float32))
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2)
    first = None
    for _ in range(60):
        loss, parts = zebrapose_loss(*net(image), mask, bits, mask)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        first = first or float(loss)
    assert float(loss) < 0.6 * first and parts["bit_error"] < 0.35
    # Pixels outside code_valid do not count: a wrong code there costs nothing.
    m, c = net(image)
    zero = torch.zeros_like(mask)
    wrong_codes = float(zebrapose_loss(m, c, mask, 1 - bits, zero)[0])
    assert wrong_codes == pytest.approx(float(zebrapose_loss(m, c, mask, bits, zero)[0]))


def test_fused_batch_norms_give_the_same_outputs():
    import copy

    from hdlr.perception.weights import fuse_batch_norms

    torch.manual_seed(1)
    net = make_pose_network(PoseNetworkConfig(bits=10, crop_size=64, channels=[8, 16, 16, 32]))
    net.train()
    net(torch.rand(8, 3, 64, 64))  # non-trivial running statistics
    net.eval()
    x = torch.rand(2, 3, 64, 64)
    with torch.no_grad():
        a, b = net(x), fuse_batch_norms(copy.deepcopy(net))(x)
    assert all(torch.allclose(p, q, atol=1e-4) for p, q in zip(a, b))
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fuse_batch_norms(copy.deepcopy(net)).modules())
