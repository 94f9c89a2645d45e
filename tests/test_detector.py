"""Detector targets decode back to their boxes; the network's shapes; its loss can be minimised."""

import numpy as np
import torch

from hdlr.perception.detector import (
    CenterNetDetector,
    DetectorConfig,
    decode_detections,
    detection_targets,
    detector_loss,
    make_detector,
    prepare_image,
)

torch.set_num_threads(1)  # the machine is shared; more threads only wait for each other


def _as_outputs(heatmap, offset, size):
    logits = torch.logit(torch.from_numpy(heatmap).clamp(1e-4, 1 - 1e-4))[None]
    return logits, torch.from_numpy(offset)[None], torch.from_numpy(size)[None]


def test_targets_decode_to_their_boxes():
    config = DetectorConfig()
    scale = 0.25  # 1280x720 -> 320x180
    boxes = {1: [600.0, 400.0, 70.0, 200.0], 2: [100.0, 80.0, 300.0, 222.0]}
    out_hw = (192 // CenterNetDetector.stride, 320 // CenterNetDetector.stride)
    heatmap, offset, size, reg_mask = detection_targets(boxes, config, scale, out_hw)
    assert heatmap.shape == (2, 48, 80) and reg_mask.sum() == 2 and heatmap.max() == 1.0
    detections = decode_detections(*_as_outputs(heatmap, offset, size), config, scale)
    for det in detections:
        assert np.allclose(det.box_xywh, boxes[det.obj_id], atol=0.5), (det, boxes[det.obj_id])
        assert det.score > 0.99


def test_boxes_are_clipped_to_the_image_when_its_size_is_given():
    config = DetectorConfig()
    scale = 0.25
    boxes = {1: [1200.0, 600.0, 160.0, 200.0], 2: [-40.0, 100.0, 300.0, 222.0]}  # past the border
    out_hw = (192 // CenterNetDetector.stride, 320 // CenterNetDetector.stride)
    outputs = _as_outputs(*detection_targets(boxes, config, scale, out_hw)[:3])
    unclipped = {d.obj_id: d.box_xywh for d in decode_detections(*outputs, config, scale)}
    clipped = {d.obj_id: d.box_xywh for d in decode_detections(*outputs, config, scale, (1280, 720))}
    assert unclipped[1][0] + unclipped[1][2] > 1300 and unclipped[2][0] < -30
    assert np.allclose(clipped[1], [1200, 600, 80, 120], atol=0.5), clipped[1]
    assert np.allclose(clipped[2], [0, 100, 260, 222], atol=0.5), clipped[2]


def test_top_k_returns_the_local_maxima_best_first():
    config = DetectorConfig()
    scale = 0.25
    out_hw = (192 // CenterNetDetector.stride, 320 // CenterNetDetector.stride)
    a = detection_targets({2: [100.0, 80.0, 300.0, 222.0]}, config, scale, out_hw)
    b = detection_targets({2: [800.0, 300.0, 200.0, 150.0]}, config, scale, out_hw)
    heatmap = np.maximum(a[0], 0.6 * b[0])  # a weaker second slab-like peak
    offset, size = a[1] + b[1], a[2] + b[2]
    outputs = _as_outputs(heatmap, offset, size)
    slabs = [d for d in decode_detections(*outputs, config, scale, top_k=3) if d.obj_id == 2]
    assert len(slabs) >= 2 and slabs[0].score > slabs[1].score
    assert np.allclose(slabs[0].box_xywh, [100, 80, 300, 222], atol=0.5)
    assert np.allclose(slabs[1].box_xywh, [800, 300, 200, 150], atol=0.5)
    assert len([d for d in decode_detections(*outputs, config, scale) if d.obj_id == 2]) == 1


def test_absent_object_has_an_empty_heatmap():
    heatmap, _, _, reg_mask = detection_targets({2: [10, 10, 50, 50]}, DetectorConfig(), 0.5, (30, 40))
    assert heatmap[0].max() == 0 and reg_mask[0].sum() == 0


def test_shapes_and_learning():
    torch.manual_seed(0)
    config = DetectorConfig(channels=[8, 8, 16, 16])
    net = make_detector(config)
    rgb = np.zeros((120, 160, 3), np.uint8)
    rgb[40:80, 60:100] = 255  # one bright square: object 2
    K = np.array([[160.0, 0, 79.5], [0, 160.0, 59.5], [0, 0, 1]])
    image, scale = prepare_image(rgb, K, config.focal_px)
    assert image.shape == (1, 3, 128, 160) and scale == 1.0
    targets = [torch.from_numpy(a)[None] for a in detection_targets({2: [60, 40, 40, 40]}, config, scale, (32, 40))]
    optimizer = torch.optim.Adam(net.parameters(), lr=5e-3)
    losses = []
    for _ in range(80):
        loss, _ = detector_loss(net(image), *targets)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(float(loss))
    assert losses[-1] < 0.3 * losses[0]
    net.eval()
    with torch.no_grad():
        det = {d.obj_id: d for d in decode_detections(*net(image), config, scale)}
    assert det[2].score > det[1].score
    assert np.allclose(det[2].box_xywh, [60, 40, 40, 40], atol=6)
