"""Faults of an RGB-D camera stream, between the RgbdSensor and its consumers."""

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from hdlr import faults

MODES = ("blackout", "frozen", "depth_dropout", "lighting", "garbage")


class CameraFaults(LeafSystem):
    """Passes the camera's images through, or while ``active`` the faulty ones.

    .. pydrake_system::

        name: CameraFaults
        input_ports:
        - color_image
        - depth_image_32f
        - active
        - elapsed_s (frozen only)
        output_ports:
        - color_image
        - depth_image_32f

    Modes (hdlr.faults): "blackout" (black colour, no depth returns), "frozen" (the last frame
    before the fault, latched at the consumer's `period_s` in the two periods before it begins,
    from the FaultWindow's ``elapsed_s``, so no frame is rendered for it otherwise), "depth_dropout" (no returns in
    `region`), "lighting" (colour times `gain`), "garbage" (uniform noise in colour and depth, drawn
    from `seed` and the frame time). Images are made only when a consumer asks for them.
    """

    def __init__(self, mode: str, period_s: float, region=(0.25, 0.25, 0.75, 0.75),
                 gain: float = 1.0, seed: int = 0):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"camera fault mode must be one of {MODES}, got {mode!r}")
        faults.region_pixels((2, 2), region)  # checks the region
        self._mode, self._region, self._gain, self._seed = mode, tuple(region), gain, seed
        self.color_image_input = self.DeclareAbstractInputPort("color_image", Value(ImageRgba8U()))
        self.depth_image_input = self.DeclareAbstractInputPort(
            "depth_image_32f", Value(ImageDepth32F()))
        self.active_input = self.DeclareVectorInputPort("active", 1)
        self._frame = self.elapsed_s_input = None
        self._period = float(period_s)
        if mode == "frozen":
            self.elapsed_s_input = self.DeclareVectorInputPort("elapsed_s", 1)
            self._frame = (self.DeclareAbstractState(Value(ImageRgba8U())),
                           self.DeclareAbstractState(Value(ImageDepth32F())))
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._latch)
        self.color_image_output = self.DeclareAbstractOutputPort(
            "color_image", lambda: Value(ImageRgba8U()), self._calc_color)
        self.depth_image_output = self.DeclareAbstractOutputPort(
            "depth_image_32f", lambda: Value(ImageDepth32F()), self._calc_depth)

    def _active(self, context) -> bool:
        return self.active_input.Eval(context)[0] > 0.5

    def _latch(self, context, state):
        # The frame a frozen stream repeats: the last one taken before the fault began.
        elapsed = self.elapsed_s_input.Eval(context)[0]
        if -2.0 * self._period - 1e-9 <= elapsed < -1e-9 and not self._active(context):
            state.get_mutable_abstract_state(int(self._frame[0])).set_value(
                self.color_image_input.Eval(context))
            state.get_mutable_abstract_state(int(self._frame[1])).set_value(
                self.depth_image_input.Eval(context))

    def _calc_color(self, context, output):
        image = self.color_image_input.Eval(context)
        if not self._active(context) or self._mode == "depth_dropout":
            output.set_value(image)
            return
        if self._mode == "frozen":
            output.set_value(context.get_abstract_state(int(self._frame[0])).get_value())
            return
        if self._mode == "blackout":
            data = faults.black_image(image.data)
        elif self._mode == "lighting":
            data = faults.scaled_image(image.data, self._gain)
        else:
            rng = np.random.default_rng([self._seed, int(round(context.get_time() * 1e3))])
            data = faults.garbage_image(image.data, rng)
        output.set_value(_rgba(data))

    def _calc_depth(self, context, output):
        image = self.depth_image_input.Eval(context)
        if not self._active(context) or self._mode == "lighting":
            output.set_value(image)
            return
        if self._mode == "garbage":
            rng = np.random.default_rng([self._seed, int(round(context.get_time() * 1e3)), 1])
            output.set_value(_depth(faults.garbage_depth(image.data, rng)))
            return
        if self._mode == "frozen":
            output.set_value(context.get_abstract_state(int(self._frame[1])).get_value())
            return
        region = (0.0, 0.0, 1.0, 1.0) if self._mode == "blackout" else self._region
        output.set_value(_depth(faults.depth_dropout(image.data, region)))


def _rgba(data: np.ndarray) -> ImageRgba8U:
    image = ImageRgba8U(data.shape[1], data.shape[0])
    image.mutable_data[:] = data
    return image


def _depth(data: np.ndarray) -> ImageDepth32F:
    image = ImageDepth32F(data.shape[1], data.shape[0])
    image.mutable_data[:] = data
    return image
