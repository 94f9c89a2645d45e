"""Contour-edge models of the peg and the slab for the edge refinement: which model edges can be
seen from a pose, sampled every few pixels, with the two faces each edge separates.

- peg (O1): the two silhouette generators of the shaft and the silhouette parts of the three rims
  (back face, shaft/chamfer, chamfer/tip face);
- slab (O2): the outer rectangle of the front face, the back rectangle's edges where a side face is
  seen (silhouette), and the front rims of the holes.
An edge of the convex parts is visible when one of its two faces faces the camera.
"""

import numpy as np


def _circle(radius, z, count, centre=(0.0, 0.0)):
    phi = np.linspace(0.0, 2 * np.pi, count, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    P = np.stack([centre[0] + radius * c, centre[1] + radius * s, np.full(count, z)], axis=1)
    T = np.stack([-s, c, np.zeros(count)], axis=1)
    radial = np.stack([c, s, np.zeros(count)], axis=1)
    return P, T, radial


def _count(length_px, step_px, lo, hi):
    return int(np.clip(np.ceil(length_px / max(step_px, 0.5)), lo, hi))


class EdgeSamples:
    """Samples of a convex model's edges (model frame, mm): points P, 3D tangents T, and per sample
    the two faces meeting there: outward normals nA, nB and directions DA, DB from the edge into
    each face. A sample is visible when exactly one face faces the camera (a silhouette), or both
    where `crease` is set (a crease between two seen faces, e.g. the slab's front rim)."""

    def __init__(self, parts):
        if parts:
            P, T, nA, nB, DA, DB, crease = (np.concatenate(x) for x in zip(*parts))
        else:
            P = T = nA = nB = DA = DB = np.zeros((0, 3))
            crease = np.zeros(0, bool)
        self.P, self.T, self.nA, self.nB, self.DA, self.DB, self.crease = P, T, nA, nB, DA, DB, crease.astype(bool)

    @staticmethod
    def part(P, T, nA, nB, DA, DB, crease: bool):
        n = len(P)
        full = lambda a: np.broadcast_to(np.asarray(a, dtype=np.float64), (n, 3))  # noqa: E731
        return P, full(T), full(nA), full(nB), full(DA), full(DB), np.full(n, crease)

    def visible(self, camera_M):
        """(P, T, D) of the samples visible from the camera centre (model frame); D into the seen face."""
        v = camera_M - self.P
        fa = np.einsum("ij,ij->i", self.nA, v) > 0
        fb = np.einsum("ij,ij->i", self.nB, v) > 0
        keep = (fa != fb) | (fa & fb & self.crease)
        D = np.where(fa[:, None], self.DA, self.DB)
        return self.P[keep], self.T[keep], D[keep]


class ObjectEdges:
    """A model's contour edges: `prepare` samples them for a pose (density: every `step_px` at that
    pose), `samples` gives the visible ones at a (nearby) pose as (P_M, T_M, D_M): points, 3D
    tangents and the direction (in the face) towards the seen face next to the edge."""

    # Rotation centre (model frame, mm) of the pose update and the continuous symmetry axis (or None).
    centre_M = np.zeros(3)
    symmetry_axis_M = None

    def prepare(self, R, t, K, step_px):
        raise NotImplementedError

    def samples(self, prepared, R, t):
        return prepared.visible(-R.T @ t)


class PegEdges(ObjectEdges):
    """The peg: shaft generators (where viewing rays graze the cylinder, recomputed per pose) and
    the silhouette parts of the tip-face, chamfer and back-face rims."""

    symmetry_axis_M = np.array([0.0, 0.0, 1.0])

    def __init__(self, radius_mm=20.0, length_mm=280.0, chamfer_mm=4.0):
        self.r, self.L, self.c = float(radius_mm), float(length_mm), float(chamfer_mm)
        self.centre_M = np.array([0.0, 0.0, -self.L / 2])

    @classmethod
    def from_geometry(cls, peg=None):
        from hdlr.models.objects import PegGeometry

        peg = peg or PegGeometry()
        return cls(peg.diameter / 2 * 1000.0, peg.length * 1000.0, peg.chamfer * 1000.0)

    def prepare(self, R, t, K, step_px):
        r, L, ch = self.r, self.L, self.c
        f = float(K[0, 0])
        depth = max(float((R @ self.centre_M + t)[2]), 1.0)
        n = _count(2 * np.pi * r * f / depth, step_px, 24, 180)
        s2 = np.sqrt(0.5)
        ez = np.array([0.0, 0.0, 1.0])
        parts = []
        for radius, z, kind in ((r - ch, 0.0, "tip"), (r, -ch, "chamfer"), (r, -L, "back")):
            P, T, radial = _circle(radius, z, n)
            cone = (radial + ez) * s2
            if kind == "tip":
                parts.append(EdgeSamples.part(P, T, ez, cone, -radial, (radial - ez) * s2, False))
            elif kind == "chamfer":
                parts.append(EdgeSamples.part(P, T, radial, cone, -ez, (ez - radial) * s2, False))
            else:
                parts.append(EdgeSamples.part(P, T, radial, -ez, ez, -radial, False))
        z0, z1 = R @ [0, 0, -L] + t, R @ [0, 0, -ch] + t
        length = np.linalg.norm(z0[:2] / max(z0[2], 1) - z1[:2] / max(z1[2], 1)) * f
        z = np.linspace(-L + 1.0, -ch - 0.5, _count(length, step_px, 4, 200))
        return EdgeSamples(parts), z

    def samples(self, prepared, R, t):
        rims, z = prepared
        cam = -R.T @ t
        P, T, D = rims.visible(cam)
        rho = np.hypot(cam[0], cam[1])
        if rho <= self.r * 1.001:  # looking along the axis: no generators
            return P, T, D
        alpha, beta = np.arctan2(cam[1], cam[0]), np.arccos(self.r / rho)
        n = len(z)
        phi = np.repeat([alpha + beta, alpha - beta], n)
        radial = np.stack([np.cos(phi), np.sin(phi), np.zeros(2 * n)], axis=1)
        G = np.column_stack([self.r * radial[:, :2], np.tile(z, 2)])
        Tg = np.broadcast_to([0.0, 0.0, 1.0], G.shape)
        return np.vstack([P, G]), np.vstack([T, Tg]), np.vstack([D, -radial])


class SlabEdges(ObjectEdges):
    """The slab: the front face's outer rectangle (silhouette or crease with a seen side face), the
    back rectangle's edges where only the side face is seen (silhouette), the holes' front rims."""

    def __init__(self, width_mm=400.0, height_mm=300.0, thickness_mm=20.0, holes=()):
        self.w, self.h, self.d = float(width_mm), float(height_mm), float(thickness_mm)
        self.holes = [(float(x), float(y), float(r)) for x, y, r in holes]  # centre x, y, radius (mm)
        self.centre_M = np.zeros(3)

    @classmethod
    def from_geometry(cls, slab=None):
        from hdlr.models.objects import SlabGeometry

        slab = slab or SlabGeometry()
        holes = [(x * 1000.0, y * 1000.0, d / 2 * 1000.0)
                 for (x, y), d in zip(slab.hole_centres_xy, slab.hole_diameters)]
        return cls(slab.width * 1000.0, slab.height * 1000.0, slab.thickness * 1000.0, holes)

    def prepare(self, R, t, K, step_px):
        f = float(K[0, 0])
        depth = max(float(t[2]), 1.0)
        hw, hh = self.w / 2, self.h / 2
        front, back = np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])
        parts = []
        # The four sides: (a corner, the edge direction, the side face's outward normal).
        sides = [((-hw, -hh), (1.0, 0.0), (0.0, -1.0)), ((hw, -hh), (0.0, 1.0), (1.0, 0.0)),
                 ((hw, hh), (-1.0, 0.0), (0.0, 1.0)), ((-hw, hh), (0.0, -1.0), (-1.0, 0.0))]
        for (x0, y0), (dx, dy), (nx, ny) in sides:
            length = self.w if dx else self.h
            s = np.linspace(0.01, 0.99, _count(length * f / depth, step_px, 8, 300)) * length
            side, inward = np.array([nx, ny, 0.0]), np.array([-nx, -ny, 0.0])
            for z, face, crease in ((0.0, front, True), (self.d, back, False)):
                P = np.stack([x0 + dx * s, y0 + dy * s, np.full(len(s), z)], axis=1)
                parts.append(EdgeSamples.part(P, (dx, dy, 0.0), face, side, inward, -face, crease))
        for x, y, radius in self.holes:
            P, T, radial = _circle(radius, 0.0, _count(2 * np.pi * radius * f / depth, step_px, 16, 120), (x, y))
            parts.append(EdgeSamples.part(P, T, front, -radial, radial, back, True))
        return EdgeSamples(parts)


def object_edges(obj_id: int) -> ObjectEdges:
    return PegEdges.from_geometry() if obj_id == 1 else SlabEdges.from_geometry()


def project_points(P_M, R, t, K):
    """Camera points X (N, 3) and pixels uv (N, 2) of model points P_M at pose (R, t)."""
    X = P_M @ R.T + t
    Z = X[:, 2]
    uv = X[:, :2] / np.maximum(Z, 1e-6)[:, None] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    return X, uv


def image_directions(X, dirs_C, K):
    """Image directions (unit, (M, 2)) of 3D directions dirs_C at camera points X."""
    Z = np.maximum(X[:, 2], 1e-6)
    du = K[0, 0] * (dirs_C[:, 0] - X[:, 0] / Z * dirs_C[:, 2]) / Z
    dv = K[1, 1] * (dirs_C[:, 1] - X[:, 1] / Z * dirs_C[:, 2]) / Z
    d = np.stack([du, dv], axis=1)
    norm = np.linalg.norm(d, axis=1)
    return d / np.maximum(norm, 1e-12)[:, None], norm
