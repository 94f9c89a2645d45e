"""Drake's two render engines behind one call: `make_render_engine("vtk" | "gl", ...)`.

RenderEngineVtk (the default) renders headless through EGL. RenderEngineGl renders through GLX and
needs an X display: where `DISPLAY` is unset, hdlr starts a virtual one (hdlr.diagrams.virtual_display).
The two differ in what they can show: VTK casts shadows and renders glTF's PBR materials (specular
highlights); GL renders Phong diffuse colour and maps only (glTF meshes take their base colour), with
no shadows. Geometry, camera and labels are the same (tests/test_render_engines.py).

One process, one engine kind: with Mesa, VTK's EGL context and GL's GLX context in one process end
it with an X error (BadAccess on glXMakeCurrent), so making the second kind is refused with a
clear error instead. Render the other kind in another process (hdlr's workers are processes).
"""

from hdlr.diagrams.virtual_display import ensure_display
from hdlr.perception.appearance import LightSpec, check_renderer

# The engine kinds this process has made (a process-wide fact about its OpenGL state, not a
# setting: see the module docstring).
_kinds_made: set[str] = set()


def light_parameters(lights: list[LightSpec]) -> list:
    """Drake LightParameters of `lights` (every field given, so the defaults are LightSpec's)."""
    from pydrake.geometry import LightParameter, Rgba

    return [LightParameter(type=light.type, color=Rgba(*light.rgb, 1.0), position=list(light.position),
                           frame=light.frame, intensity=float(light.intensity), direction=list(light.direction),
                           cone_angle=float(light.cone_angle_deg))
            for light in lights]


def _refuse_mixing(renderer: str) -> None:
    others = _kinds_made - {renderer}
    if others:
        raise RuntimeError(
            f"this process already made a {'/'.join(sorted(others))} render engine; Drake's VTK (EGL) and "
            f"GL (GLX) engines cannot share a process (X error BadAccess): render with "
            f"renderer {renderer!r} in another process")


def make_render_engine(renderer: str, clear_rgb, lights: list[LightSpec], cast_shadows: bool = False,
                       shadow_map_size: int = 256):
    """A Drake render engine of kind `renderer` ("vtk" or "gl") clearing to `clear_rgb` with `lights`.
    `cast_shadows` (spot and directional lights' shadow maps of `shadow_map_size` texels) is VTK's
    only; GL has no shadows. (No environment maps: VTK prefilters one for about a minute per engine
    on a CPU renderer, measured; every dataset setting makes a new engine.)"""
    check_renderer(renderer)
    _refuse_mixing(renderer)
    if renderer == "vtk":
        from pydrake.geometry import MakeRenderEngineVtk, RenderEngineVtkParams

        params = RenderEngineVtkParams()
        params.backend = "EGL"  # headless, no display needed
        params.default_clear_color = list(clear_rgb)
        params.lights = light_parameters(lights)
        if cast_shadows:
            params.cast_shadows = True
            params.shadow_map_size = int(shadow_map_size)
        engine = MakeRenderEngineVtk(params)
    else:
        from pydrake.geometry import MakeRenderEngineGl, RenderEngineGlParams, Rgba

        ensure_display()
        params = RenderEngineGlParams()
        params.default_clear_color = Rgba(*[float(c) for c in clear_rgb], 1.0)
        params.lights = light_parameters(lights)
        engine = MakeRenderEngineGl(params)
    _kinds_made.add(renderer)
    return engine
