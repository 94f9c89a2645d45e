"""The pose of the occluder board, a SceneGraph geometry source of its own."""

from pydrake.common.value import Value
from pydrake.geometry import FramePoseVector
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from hdlr import faults

# Where the board waits while it is not crossing: far under the floor, out of every view.
PARKED = RigidTransform([0.0, 0.0, -50.0])


class OccluderPose(LeafSystem):
    """Moves the board across the camera's view between the camera and the slab.

    .. pydrake_system::

        name: OccluderPose
        input_ports:
        - body_poses
        - active
        - elapsed_s
        output_ports:
        - geometry_pose

    While ``active`` the board's frame is at X_WC · X_C(board) (hdlr.faults.occluder_pose_C:
    `distance_m` ahead of the camera, crossing the image along C x over `duration_s`), the
    camera pose X_WC read from the flange body's pose in ``body_poses``; otherwise parked.
    """

    def __init__(self, frame_id, flange_body_index: int, X_FC: RigidTransform,
                 distance_m: float, sweep_half_width_m: float, duration_s: float):
        super().__init__()
        self._frame_id, self._flange = frame_id, int(flange_body_index)
        self._X_FC, self._distance = X_FC, float(distance_m)
        self._half_width, self._duration = float(sweep_half_width_m), float(duration_s)
        self.body_poses_input = self.DeclareAbstractInputPort(
            "body_poses", Value([RigidTransform()]))
        self.active_input = self.DeclareVectorInputPort("active", 1)
        self.elapsed_s_input = self.DeclareVectorInputPort("elapsed_s", 1)
        self.geometry_pose_output = self.DeclareAbstractOutputPort(
            "geometry_pose", lambda: Value(FramePoseVector()), self._calc_pose)

    def _calc_pose(self, context, output):
        poses = output.get_mutable_value()
        poses.clear()
        if self.active_input.Eval(context)[0] <= 0.5:
            poses.set_value(self._frame_id, PARKED)
            return
        progress = self.elapsed_s_input.Eval(context)[0] / self._duration
        X_WC = self.body_poses_input.Eval(context)[self._flange] @ self._X_FC
        poses.set_value(self._frame_id, X_WC @ faults.occluder_pose_C(
            progress, self._distance, self._half_width))
