"""Open3D, imported for reproducible results: its OpenMP reductions (the normal equations of ICP)
sum in an order that depends on the thread schedule, so that one registration run 20 times on two
threads gave 4 different transforms (bitwise); on one thread it gives one. In a closed loop such
last-bit differences grow: the same case and seed took different paths in a campaign worker and
in `hdlr run` (session 8); this is one cause found, not shown to be the only one. Every hdlr module
imports Open3D through `open3d()`.
"""

from __future__ import annotations

_READY = False
# Open3D's OpenMP threads (1: bitwise reproducible; the clouds here are a few thousand points).
THREADS = 1


def open3d():
    """The open3d module, its thread count set to `THREADS` (once per process)."""
    global _READY
    import open3d as o3d

    if not _READY:
        o3d.utility.set_max_threads(THREADS)
        _READY = True
    return o3d
