"""One look: detect both objects, estimate each one's pose (ZebraPose-style), optionally refine with depth.

`PoseEstimatorPipeline.load_default()` loads the weights shipped in `hdlr/models/weights/`;
`estimate(rgb, depth_m, K)` returns `{obj_id: PoseEstimate}` for the peg (1) and the slab (2). An
object without a pose (bad image, no detection, too few inliers) gets `X_CO=None` and the reason;
nothing here invents a pose.

Scales: the detector sees the image resized to focal length `DetectorConfig.focal_px`, the pose
networks crops of the image resized to `EstimatorConfig.working_focal_px` (the training data's
focal length, 384 px = the 640x480 stream), so every network sees objects at the size it learnt.
"""

import dataclasses
import functools
from pathlib import Path

import cv2
import numpy as np

from hdlr.perception import look_geometry
from hdlr.perception.depth_refinement import icp_target, refine_pose_with_depth
from hdlr.perception.edge_depth import refine_with_edges_and_depth
from hdlr.perception.edge_models import object_edges
from hdlr.perception.edge_refinement import MaskSampler, edge_support, refine_pose_with_edges
from hdlr.perception.estimator_config import EstimatorConfig
from hdlr.perception.held_refinement import held_gradient, refine_estimate_on_earlier
from hdlr.perception.look_geometry import depth_primitives, full_resolution_mask, image_problem, orthonormal
from hdlr.perception.pattern_aliases import grid_pitches_mm, resolve_aliases
from hdlr.perception.pose_estimate import OBJECT_NAMES, SOURCE_NETWORK, PoseEstimate  # noqa: F401 (re-exported)
from hdlr.perception.pose_solver import SquareCrop, correspondences_from_codes, solve_pnp
from hdlr.perception.primitive_fits import model_pixels
from hdlr.perception.priors import prior_box, prior_search, range_starts, within_gate
from hdlr.perception.weights import WEIGHTS_DIR, build_network, load_weights


class PoseEstimatorPipeline:
    """Detector + one pose network per object + PnP-RANSAC (+ depth refinement)."""

    def __init__(self, detector, pose_networks: dict, leaf_centroids: dict, config: EstimatorConfig | None = None,
                 models: dict | None = None):
        self.detector = detector
        self.pose_networks = pose_networks
        self.leaf_centroids = leaf_centroids
        self.config = config or EstimatorConfig()
        self._models = models or {}  # obj_id -> (vertices mm, faces): for depth refinement and drawing
        self._raycasters = {}
        self._icp_targets = {}
        self._edge_models = {}
        self._primitives_cache = None
        unknown = set(self.config.object_thresholds) - set(OBJECT_NAMES.values())
        if unknown:
            raise ValueError(f"object_thresholds: unknown objects {sorted(unknown)}; "
                             f"expected some of {sorted(OBJECT_NAMES.values())}")

    def detection_threshold(self, obj_id: int) -> float:
        """The detection score under which the object counts as not detected."""
        return self.config.object_thresholds.get(OBJECT_NAMES[obj_id], self.config.detection_threshold)

    @classmethod
    def load(cls, weights_dir: Path, config: EstimatorConfig | None = None) -> "PoseEstimatorPipeline":
        weights_dir = Path(weights_dir)
        detector_path = weights_dir / "detector.pt"
        detector = build_network(load_weights(detector_path), detector_path)
        networks, centroids = {}, {}
        for obj_id, name in OBJECT_NAMES.items():
            path = weights_dir / f"pose_{name}.pt"
            payload = load_weights(path)
            networks[obj_id] = build_network(payload, path)
            centroids[obj_id] = np.asarray(payload["leaf_centroids"], dtype=np.float64)
        return cls(detector, networks, centroids, config)

    @classmethod
    def load_default(cls, depth_refine: bool = False, config: EstimatorConfig | None = None) -> "PoseEstimatorPipeline":
        """The shipped weights (hdlr/models/weights/)."""
        config = config or EstimatorConfig()
        config.depth_refine = depth_refine or config.depth_refine
        return cls.load(WEIGHTS_DIR, config)

    def model(self, obj_id: int):
        """(vertices mm, faces) of the object's mesh (the shipped BOP models)."""
        if obj_id not in self._models:
            from hdlr.models.objects import BOP_MODELS_DIR
            from hdlr.perception.bop import load_ply

            self._models[obj_id] = load_ply(BOP_MODELS_DIR / f"obj_{obj_id:06d}.ply")
        return self._models[obj_id]

    def _edges(self, obj_id):
        """The object's contour-edge model for edge refinement."""
        if obj_id not in self._edge_models:
            self._edge_models[obj_id] = object_edges(obj_id)
        return self._edge_models[obj_id]

    @property
    def _primitives(self):
        if self._primitives_cache is None:
            self._primitives_cache = depth_primitives()
        return self._primitives_cache

    def _raycaster(self, obj_id):
        if obj_id not in self._raycasters:
            from hdlr.perception.surface_codes import ModelRaycaster

            self._raycasters[obj_id] = ModelRaycaster(*self.model(obj_id))
        return self._raycasters[obj_id]

    def _icp_target(self, obj_id):
        if obj_id not in self._icp_targets:
            self._icp_targets[obj_id] = icp_target(*self.model(obj_id), seed=obj_id)
        return self._icp_targets[obj_id]

    uses_earlier_images = property(lambda self: self.config.held.enabled and not self.config.depth_refine,
                                   doc="Whether `estimate` refines held objects on earlier images (no depth).")

    def held_frame(self, obj_id, color_rgb, K, X_CO):
        """The image's gradient around the object's contour at X_CO (m), for later looks' `earlier`
        (None where the image's edges do not confirm the pose)."""
        return None if X_CO is None or image_problem(color_rgb, K) else held_gradient(
            X_CO, np.ascontiguousarray(np.asarray(color_rgb)[..., :3]), K, self._edges(obj_id), self.config)

    def estimate(self, color_rgb, depth_m=None, K=None, priors: dict | None = None, earlier: dict | None = None
                 ) -> dict:
        """{obj_id: PoseEstimate} for one RGB image (H, W, 3) uint8, an optional depth image (H, W) in m, and K.

        `priors` {obj_id: X_CO (RigidTransform, m)}: a known approximate pose of an object (the peg's
        nominal mount on the wrist). It is a second starting pose for the edge refinement besides PnP's;
        the start whose refined contour is better supported by the image's edges wins (`from_prior`).
        For the objects in `config.prior_box` the model's box at the prior is also a detection (where
        the detector misses the object, or its detections' poses are not confirmed). An unconfirmed
        prior gives no estimate.
        `earlier` {obj_id: [held_frame, ...]}: without depth, a held object's pose is refined on
        earlier images too (`config.held`).
        """
        import torch

        torch.set_num_threads(max(1, self.config.threads))
        ids = list(OBJECT_NAMES)
        none = lambda reason: {i: PoseEstimate(i, None, 0.0, reason=reason) for i in ids}  # noqa: E731
        reason = image_problem(color_rgb, K)
        if reason:
            return none(reason)
        rgb = np.ascontiguousarray(color_rgb[..., :3])
        K = np.asarray(K, dtype=np.float64)
        from hdlr.perception.detector import decode_detections, prepare_image

        with torch.no_grad():
            tensor, det_scale = prepare_image(rgb, K, self.detector.config.focal_px)
            candidates = {}
            for d in decode_detections(*self.detector(tensor), self.detector.config, det_scale,
                                       (rgb.shape[1], rgb.shape[0]), max(1, self.config.detection_candidates)):
                candidates.setdefault(d.obj_id, []).append(d)  # best first
            detections = {obj_id: c[0] for obj_id, c in candidates.items()}
        s = self.config.working_focal_px / K[0, 0]
        h, w = rgb.shape[:2]
        size = (max(1, int(round(w * s))), max(1, int(round(h * s))))
        s = size[0] / w
        working = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        # Pixel centres: x_working = s * (x + 0.5) - 0.5.
        K_w = np.array([[K[0, 0] * s, 0, s * (K[0, 2] + 0.5) - 0.5],
                        [0, K[1, 1] * s, s * (K[1, 2] + 0.5) - 0.5],
                        [0, 0, 1]])
        depth_mm = None
        if self.config.depth_refine and depth_m is not None:
            # float32 and no nan_to_num over the whole frame (~8 ms): depth refinement reads only the
            # masked pixels and a window around them, and treats non-finite or non-positive depth as missing.
            depth_mm = np.multiply(depth_m, 1000.0, dtype=np.float32)
        results, maps, missed = {}, {}, {}
        # Computed only where needed (it runs the pose network): {obj_id: Detection or None}.
        box_detection = functools.cache(
            lambda i: self._prior_detection(i, (priors or {}).get(i), K, working, s, rgb.shape))
        for obj_id in ids:
            det = detections.get(obj_id)
            if det is None or det.score < self.detection_threshold(obj_id):
                score = 0.0 if det is None else det.score
                missed[obj_id] = PoseEstimate(obj_id, None, 0.0, reason=f"no detection (best score {score:.2f})",
                                              detection_score=score,
                                              detection_box=None if det is None else det.box_xywh)
                # The detector missed an object whose prior says where it is: the prior's box stands in.
                det = box_detection(obj_id)
                if det is None:
                    results[obj_id] = missed[obj_id]
                    continue
                detections[obj_id] = det
            maps[obj_id] = self._network_maps(obj_id, working, look_geometry.working_box(det.box_xywh, s))
        for obj_id, (crop, mask_prob, code_prob) in maps.items():
            others = self._occluders(obj_id, maps, s)
            prior = (priors or {}).get(obj_id)
            best = self._estimate_object(obj_id, detections[obj_id], crop, mask_prob, code_prob, K_w, s, K,
                                         depth_mm, rgb, others, prior)
            # Further peaks of the heatmap, then the prior's box (a grey pillar can outscore the peg).
            # A pose from the prior's box counts only where the image's edges confirm it.
            alternatives = [d for d in candidates.get(obj_id, [])[1:] if d.score >= self.detection_threshold(obj_id)]
            for det in alternatives + ([None] if obj_id not in missed else []):
                if self._verified(best):
                    break
                det, from_box = (box_detection(obj_id), True) if det is None else (det, False)
                if det is None:
                    break
                alt = self._network_maps(obj_id, working, look_geometry.working_box(det.box_xywh, s))
                estimate = self._estimate_object(obj_id, det, *alt, K_w, s, K, depth_mm, rgb, others, prior)
                if estimate.ok and (not best.ok or estimate.score > best.score) and (
                        self._verified(estimate) or not from_box):
                    best = estimate
            results[obj_id] = missed[obj_id] if obj_id in missed and not self._verified(best) else best
        for obj_id in ids:
            prior = (priors or {}).get(obj_id)
            if obj_id in missed and not results[obj_id].ok and prior is not None and self.config.prior_only \
                    and self.config.rgb_refine:
                results[obj_id] = self._estimate_from_prior(obj_id, prior, rgb, K, self._occluders(obj_id, maps, s),
                                                            results[obj_id])
        if self.uses_earlier_images and depth_mm is None:
            for obj_id, gradients in (earlier or {}).items():
                if obj_id in results and gradients:
                    results[obj_id] = refine_estimate_on_earlier(results[obj_id], gradients, rgb, K,
                                                                 self._edges(obj_id), self.config)
        return {i: results[i] for i in ids}

    def _occluders(self, obj_id, maps, s) -> list:
        """The other objects' masks, whose pixels the edge refinement skips; none for an object nothing
        stands in front of (`config.unoccluded`: the held peg; the slab's mask can spill onto it)."""
        if not self.config.rgb_refine or OBJECT_NAMES[obj_id] in self.config.unoccluded:
            return []
        return [MaskSampler.from_crop(m[1], m[0], s) for i, m in maps.items() if i != obj_id]

    def _prior_detection(self, obj_id, prior, K, working, s, shape):
        """A detection from the model's box at the prior pose (objects in `config.prior_box`), scored as
        the weakest detection accepted (`prior_only_score`), or None. The box is then re-cut around
        the pose network's own mask `prior_box_recrops` times: the prior is up to ~45 px off, and a
        crop that far off gave PnP a peg 108 mm too far (after one re-cut 11 mm, after two 2.5 mm,
        the last two confirmed by the edges; seed 706 case 4's first look)."""
        if prior is None or OBJECT_NAMES.get(obj_id) not in self.config.prior_box:
            return None
        from hdlr.perception.detector import Detection

        h, w = shape[:2]
        box = prior_box(self.model(obj_id)[0], prior, K, w, h)
        for _ in range(self.config.prior_box_recrops if box is not None else 0):
            crop, mask_prob, _ = self._network_maps(obj_id, working, look_geometry.working_box(box, s))
            box = look_geometry.mask_box(mask_prob, crop, s, (h, w), self.config.pnp.mask_threshold) or box
        return None if box is None else Detection(obj_id, box, float(self.config.prior_only_score))

    def _estimate_from_prior(self, obj_id, prior, rgb, K, others, missed):
        """The pose refined on the edges from the prior alone, if the image confirms it; else `missed`."""
        from pydrake.math import RigidTransform, RotationMatrix

        refined = [refine_pose_with_edges(prior.rotation().matrix(), 1000.0 * prior.translation(), rgb, K,
                                          self._edges(obj_id), edges, None, others)
                   for edges in self._prior_edges(obj_id, prior)]
        refined = [e for e in refined if e.usable and e.support >= self.config.min_verification
                   and self._within_gate(e, prior, obj_id)]
        if not refined:
            return missed
        edge = max(refined, key=lambda e: self._common_support(obj_id, e, rgb, K)) if len(refined) > 1 else refined[0]
        X_CO = RigidTransform(RotationMatrix(orthonormal(edge.R_CM)), np.asarray(edge.t_CM_mm) / 1000.0)
        return PoseEstimate(obj_id, X_CO, float(self.config.prior_only_score * edge.support),
                            source=SOURCE_NETWORK + "+prior-only+edges", detection_box=missed.detection_box,
                            detection_score=missed.detection_score, edge_refined=True,
                            edge_support=edge.support, from_prior=True)

    def _prior_edges(self, obj_id, prior) -> list:
        """The edge settings the prior start is refined with: the usual ones, and for a peg prior
        as far off as the camera's mount allows also a wider search (each a start of its own: the
        wide search can jump onto other objects' edges where the usual one was right)."""
        if OBJECT_NAMES.get(obj_id) == "slab":  # its prior is a prediction: the hole grid aliases
            return [self.config.edges]
        wide = prior_search(self.config.edges, prior, self.config.prior_search_px)
        return [self.config.edges] if wide is self.config.edges else [self.config.edges, wide]

    def _common_support(self, obj_id, edge, rgb, K) -> float:
        """Edge-confirmed contour samples of a refined pose, scored alike whatever its start."""
        return float(np.prod(edge_support(edge.R_CM, edge.t_CM_mm, rgb, K, self._edges(obj_id), self.config.edges)))

    def _within_gate(self, edge, prior, obj_id) -> bool:
        """The refined pose lies within the prior's gate (translation, angle between z axes): a
        GatedPrior's own, else the config's for the object."""
        c = self.config
        gate = ((c.target_prior_gate_mm, c.target_prior_gate_deg) if OBJECT_NAMES.get(obj_id) == "slab"
                else (c.prior_gate_mm, c.prior_gate_deg))
        return within_gate(edge.R_CM, edge.t_CM_mm, prior, *gate)

    def _resolve_aliases(self, obj_id, edge, rgb, K, others, prior):
        """(edge result, whether it moved to an alias) of the refined pose against its pattern
        aliases (the slab's hole grid), inside the prior's gate when there is a prior."""
        if not self.config.resolve_aliases or OBJECT_NAMES.get(obj_id) != "slab":
            return edge, False
        from hdlr.models.objects import SlabGeometry

        def refine(R0, t0):
            result = refine_pose_with_edges(R0, t0, rgb, K, self._edges(obj_id), self.config.edges, None, others)
            if result.usable and prior is not None and not self._within_gate(result, prior, obj_id):
                return dataclasses.replace(result, applied=False, kept_start=False)
            return result

        best, shift = resolve_aliases(edge, refine, grid_pitches_mm(SlabGeometry().hole_centres_xy))
        return (best, True) if any(shift) else (edge, False)

    def _verified(self, estimate) -> bool:
        """The pose is confirmed by the image: its contour is on the image's edges (or, without edge
        refinement, PnP found it)."""
        if not estimate.ok:
            return False
        return estimate.edge_support >= self.config.min_verification if self.config.rgb_refine else True

    def _network_maps(self, obj_id, working, box_w):
        """(crop, mask probabilities (n, n), code bit probabilities (bits, n, n)) of the object's pose network."""
        import torch

        network = self.pose_networks[obj_id]
        n_in = network.config.crop_size
        crop = SquareCrop.around_box(box_w, self.config.crop_scale)
        image = torch.from_numpy(crop.cut(working, n_in)).permute(2, 0, 1).float().div_(255.0)[None]
        with torch.no_grad():
            mask_logits, code_logits = network(image)
        return crop, torch.sigmoid(mask_logits[0, 0]).numpy(), torch.sigmoid(code_logits[0]).numpy()

    def _estimate_object(self, obj_id, det, crop, mask_prob, code_prob, K_w, s, K, depth_mm, rgb=None, others=(),
                         prior=None):
        uv_w, p_M, _ = correspondences_from_codes(mask_prob, code_prob, crop, self.leaf_centroids[obj_id],
                                                  self.config.pnp)
        pnp = solve_pnp(uv_w, p_M, K_w, self.config.pnp)
        base = dict(detection_box=det.box_xywh, detection_score=det.score)
        refine_edges = self.config.rgb_refine and rgb is not None
        use_prior = prior is not None and refine_edges
        if pnp.R_CM is None and not use_prior:
            return PoseEstimate(obj_id, None, 0.0, pnp.inliers, pnp.inlier_ratio, reason=pnp.reason, **base)
        uv = (uv_w + 0.5) / s - 0.5
        if depth_mm is not None:
            # Depth refinement wants the mask at the depth image's full resolution, not the 64 x 64 grid.
            uv = full_resolution_mask(mask_prob, crop, s, depth_mm.shape, self.config.pnp.mask_threshold)
        source, refined, edge_refined, support, from_prior = SOURCE_NETWORK, False, False, 0.0, False
        R, t = pnp.R_CM, pnp.t_CM_mm
        if refine_edges:
            starts = [] if pnp.R_CM is None else [(False, pnp.R_CM, pnp.t_CM_mm, self.config.edges)]
            if use_prior:
                R_p, t_p = prior.rotation().matrix(), 1000.0 * prior.translation()
                starts += [(True, R_p, t_p, edges) for edges in self._prior_edges(obj_id, prior)]
                if OBJECT_NAMES.get(obj_id) in self.config.range_start:
                    starts += [(True, R0, t0, self.config.edges)
                               for R0, t0 in range_starts(prior, self.config.range_start_offsets_mm)]
            mask = MaskSampler.from_crop(mask_prob, crop, s)
            best, best_support = None, -1.0
            for is_prior, R0, t0, edges in starts:
                # The prior start trusts no network mask: when the prior is needed, the networks are what
                # failed, and the peg (the object with a prior) is nearest the camera: no mask hides it.
                edge = refine_pose_with_edges(R0, t0, rgb, K, self._edges(obj_id), edges,
                                              None if is_prior else mask, [] if is_prior else others)
                # Contour samples confirmed on image edges: a far-off pose with a tiny, partly
                # matching contour must not beat the object's whole outline. Several starts are scored
                # alike, without a mask (the network's start was refined inside its mask: fewer samples).
                # A start the refinement could not improve is kept as it is (edge.usable). Poses outside
                # the prior's gate are not scored.
                if not edge.usable or (prior is not None and not self._within_gate(edge, prior, obj_id)):
                    continue
                confirmed = (self._common_support(obj_id, edge, rgb, K) if len(starts) > 1
                             else edge.support * edge.matches)
                if confirmed > best_support:
                    best, best_support = (is_prior, edge), confirmed
            if best is None and pnp.R_CM is None:
                return PoseEstimate(obj_id, None, 0.0, pnp.inliers, pnp.inlier_ratio,
                                    reason=f"{pnp.reason}; the prior pose is not confirmed by the image's edges",
                                    **base)
            if best is not None:
                from_prior, edge = best
                edge, shifted = self._resolve_aliases(obj_id, edge, rgb, K, others, prior)
                source += "+alias" if shifted else ""
                R, t, edge_refined, support = edge.R_CM, edge.t_CM_mm, True, edge.support
                source += ("+prior" if from_prior else "") + "+edges"
        if refine_edges and not edge_refined and OBJECT_NAMES.get(obj_id) in self.config.require_verified:
            return PoseEstimate(obj_id, None, 0.0, pnp.inliers, pnp.inlier_ratio,
                                reason="not verified: the edge refinement could not confirm the pose", **base)
        if edge_refined and depth_mm is not None and obj_id == 1 and self.config.edge_depth.enabled:
            R, t, joint, _ = refine_with_edges_and_depth(R, t, rgb, K, self._edges(obj_id), depth_mm,
                                                         self._raycaster(obj_id), self.model(obj_id)[0],
                                                         self.config.edge_depth, self.config.min_verification)
            source += "+edge-depth" if joint else ""
        method = self.config.depth.method_for(obj_id)
        # The guard trusts RGB in all but the range: a pose the edges did not confirm may sit beside
        # the object, its pixels on the background (a test case: a raw PnP peg pose 10 mm off
        # sideways, moved 34 mm too far by its background's depth, then tracked: silent failure).
        if depth_mm is not None and method != "none" and (edge_refined or method != "guard"):
            if from_prior or method == "guard":
                # The pose came from the prior start because the network's mask was not the object
                # (measured in the loop: a slab mask on clutter 1.4 m away left the depth refinement
                # "too few pixels see the model" for a whole look): take the pixels the model covers
                # at the pose instead. The guard checks the pose's own range: its pixels too.
                uv = model_pixels(self._raycaster(obj_id), self.model(obj_id)[0], R, t, K, depth_mm.shape)
            points, normals, tree = self._icp_target(obj_id) if method == "icp" else (None, None, None)
            result = refine_pose_with_depth(R, t, depth_mm, uv, K, self._raycaster(obj_id),
                                            dataclasses.replace(self.config.depth, method=method), points, normals,
                                            primitive=self._primitives[obj_id], model_tree=tree)
            R, t, refined = result.R_CM, result.t_CM_mm, result.applied
            source += "+depth" if refined else ""
        from pydrake.math import RigidTransform, RotationMatrix

        R = orthonormal(R)
        X_CO = RigidTransform(RotationMatrix(R), t / 1000.0)
        verification = support if edge_refined else pnp.inlier_ratio
        return PoseEstimate(obj_id, X_CO, float(det.score * verification), pnp.inliers, pnp.inlier_ratio,
                            source=source, depth_refined=refined, edge_refined=edge_refined,
                            edge_support=support, from_prior=from_prior, mask_uv=uv, **base)
