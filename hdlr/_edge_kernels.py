"""Compiled (numba) kernels of the edge refinement (hdlr.perception.edge_refinement).

Twins of the numpy code, for the pose tracker's many small matchings, where numpy's per-call
overhead dominated (160 samples: 1.5 ms a Gauss-Newton step in numpy, 0.05 ms here):
`project_samples` (`_Problem.visible`'s geometry), `search_edges` (`edge_search.search_edges`) and
`edge_step` (`_robust_step` without `extra` residuals: the same residuals, Jacobians, robust scale
and Tukey weights, damped solve and update). The arithmetic is the same but the summation order and
the bilinear sampling (cv2.remap rounds points to 1/32 px) are not, so the pairs agree to rounding
(tests/test_edge_kernels.py), not bit for bit: the estimator keeps the numpy code
(`EdgeRefinementConfig.compiled`, off there), so the look-then-move campaigns are unchanged.
"""

import numpy as np
from numba import njit


@njit(cache=True)
def edge_normal_equations(R, t, P_M, n, target, fx, fy, cx, cy, centre_M, axis_M, has_axis, tukey_c, min_scale):
    """(H, g, weighted samples, c, B) of one robust Gauss-Newton step of the pose (R, t) on the samples
    P_M (m, 3) with image normals n (m, 2) and targets n . m (m,): the residuals e = n . uv - target,
    their Jacobian J = [J_w B, n^T d(uv)/dX] for a rotation about c = R centre_M + t in the basis B
    (without the spin about the symmetry axis R axis_M where has_axis), Tukey weights at the scale
    max(1.4826 median |e|, min_scale); H = J^T W J, g = J^T W e (undamped)."""
    m = P_M.shape[0]
    c = R @ centre_M + t
    if has_axis:
        a = R @ axis_M
        ref = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(a, ref)
        e1 = e1 / np.sqrt(e1[0] * e1[0] + e1[1] * e1[1] + e1[2] * e1[2])
        B = np.empty((3, 2))
        B[:, 0] = e1
        B[:, 1] = np.cross(a, e1)
    else:
        B = np.eye(3)
    k = B.shape[1]
    dof = k + 3
    J = np.empty((m, dof))
    e = np.empty(m)
    for i in range(m):
        X0 = R[0, 0] * P_M[i, 0] + R[0, 1] * P_M[i, 1] + R[0, 2] * P_M[i, 2] + t[0]
        X1 = R[1, 0] * P_M[i, 0] + R[1, 1] * P_M[i, 1] + R[1, 2] * P_M[i, 2] + t[1]
        X2 = R[2, 0] * P_M[i, 0] + R[2, 1] * P_M[i, 1] + R[2, 2] * P_M[i, 2] + t[2]
        u = X0 / X2 * fx + cx
        v = X1 / X2 * fy + cy
        e[i] = u * n[i, 0] + v * n[i, 1] - target[i]
        j0 = n[i, 0] * fx / X2
        j1 = n[i, 1] * fy / X2
        j2 = -(n[i, 0] * fx * X0 + n[i, 1] * fy * X1) / X2**2
        y0, y1, y2 = X0 - c[0], X1 - c[1], X2 - c[2]
        w0 = y1 * j2 - y2 * j1
        w1 = y2 * j0 - y0 * j2
        w2 = y0 * j1 - y1 * j0
        for q in range(k):
            J[i, q] = w0 * B[0, q] + w1 * B[1, q] + w2 * B[2, q]
        J[i, k], J[i, k + 1], J[i, k + 2] = j0, j1, j2
    scale = max(1.4826 * np.median(np.abs(e)), min_scale)
    H = np.zeros((dof, dof))
    g = np.zeros(dof)
    weighted = 0
    for i in range(m):
        r = e[i] / (tukey_c * scale)
        if abs(r) >= 1:
            continue
        w = (1 - r * r) ** 2
        weighted += 1
        for a_ in range(dof):
            wa = w * J[i, a_]
            g[a_] += wa * e[i]
            for b_ in range(dof):
                H[a_, b_] += wa * J[i, b_]
    return H, g, weighted, c, B


@njit(cache=True)
def _solve(A, b):
    """x with A x = b by Gaussian elimination with partial pivoting (A small, copied); ok False
    where a pivot vanishes or the result is not finite."""
    n = b.shape[0]
    M = A.copy()
    x = b.copy()
    for col in range(n):
        pivot = col
        for row in range(col + 1, n):
            if abs(M[row, col]) > abs(M[pivot, col]):
                pivot = row
        if not abs(M[pivot, col]) > 0:
            return x, False
        if pivot != col:
            for q in range(n):
                M[col, q], M[pivot, q] = M[pivot, q], M[col, q]
            x[col], x[pivot] = x[pivot], x[col]
        for row in range(col + 1, n):
            f = M[row, col] / M[col, col]
            for q in range(col, n):
                M[row, q] -= f * M[col, q]
            x[row] -= f * x[col]
    for row in range(n - 1, -1, -1):
        s = x[row]
        for q in range(row + 1, n):
            s -= M[row, q] * x[q]
        x[row] = s / M[row, row]
    return x, bool(np.all(np.isfinite(x)))


@njit(cache=True)
def _rotation(omega):
    """exp([omega]x) (Rodrigues' formula)."""
    theta = np.sqrt(omega[0] ** 2 + omega[1] ** 2 + omega[2] ** 2)
    R = np.eye(3)
    if theta < 1e-300:
        return R
    k = omega / theta
    s, c = np.sin(theta), np.cos(theta)
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return R + s * K + (1 - c) * (K @ K)


@njit(cache=True)
def edge_step(R, t, P_M, n, target, fx, fy, cx, cy, centre_M, axis_M, has_axis, tukey_c, min_scale, damping):
    """(R, t) after one damped robust step (`edge_normal_equations`, Levenberg-Marquardt damping
    relative to H's diagonal, as _robust_step's numpy update); the input pose where the step cannot
    be taken (fewer weighted samples than unknowns, a singular or non-finite system)."""
    H, g, weighted, c, B = edge_normal_equations(R, t, P_M, n, target, fx, fy, cx, cy, centre_M, axis_M,
                                                 has_axis, tukey_c, min_scale)
    dof = H.shape[0]
    if weighted < dof:
        return R, t
    for q in range(dof):
        H[q, q] += damping * H[q, q] + 1e-9
    x, ok = _solve(H, -g)
    if not ok:
        return R, t
    k = B.shape[1]
    omega = B @ x[:k]
    dR = _rotation(omega)
    return dR @ R, dR @ (t - c) + c + x[k:]


@njit(cache=True)
def _direction(X0, X1, X2, d0, d1, d2, fx, fy):
    # image_directions for one point: the unit image direction of the 3D direction d at X, and its length.
    Z = max(X2, 1e-6)
    du = fx * (d0 - X0 / Z * d2) / Z
    dv = fy * (d1 - X1 / Z * d2) / Z
    norm = np.sqrt(du * du + dv * dv)
    scale = max(norm, 1e-12)
    return du / scale, dv / scale, norm


@njit(cache=True)
def project_samples(P, T, D, R, t, fx, fy, cx, cy, width, height, margin):
    """(uv (m, 2), normals (m, 2), side (m,), keep (m,)) of visible contour samples (model points P,
    tangents T, inward directions D) at pose (R, t): `_Problem.visible`'s geometry before its mask
    tests (in front of the camera, a tangent and a side in the image, `margin` px inside it)."""
    m = P.shape[0]
    uv = np.empty((m, 2))
    normals = np.empty((m, 2))
    side = np.zeros(m)
    keep = np.zeros(m, dtype=np.bool_)
    for i in range(m):
        X = R @ P[i] + t
        Tc = R @ T[i]
        Dc = R @ D[i]
        Z = max(X[2], 1e-6)
        uv[i, 0] = X[0] / Z * fx + cx
        uv[i, 1] = X[1] / Z * fy + cy
        tu, tv, tlen = _direction(X[0], X[1], X[2], Tc[0], Tc[1], Tc[2], fx, fy)
        iu, iv, _ = _direction(X[0], X[1], X[2], Dc[0], Dc[1], Dc[2], fx, fy)
        normals[i, 0], normals[i, 1] = -tv, tu
        dot = -tv * iu + tu * iv
        side[i] = 1.0 if dot > 0 else (-1.0 if dot < 0 else 0.0)
        keep[i] = (X[2] > 1.0 and tlen > 1e-9 and side[i] != 0 and margin <= uv[i, 0] <= width - 1 - margin
                   and margin <= uv[i, 1] <= height - 1 - margin)
    return uv, normals, side, keep


@njit(cache=True)
def _bilinear(G, x, y, out):
    # out[:] = G (h, w, C) at (x, y), bilinear, 0 outside (cv2.remap's BORDER_CONSTANT 0).
    h, w, channels = G.shape
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    for ch in range(channels):
        out[ch] = 0.0
    for dy in range(2):
        yy = y0 + dy
        if yy < 0 or yy >= h:
            continue
        wy = fy if dy else 1.0 - fy
        for dx in range(2):
            xx = x0 + dx
            if xx < 0 or xx >= w:
                continue
            wxy = (fx if dx else 1.0 - fx) * wy
            for ch in range(channels):
                out[ch] += wxy * G[yy, xx, ch]


@njit(cache=True)
def search_edges(gx, gy, origin_x, origin_y, uv, normals, search_px, lo, hi, min_gradient, min_direction_cos,
                 distance_sigma):
    """(offset (m,), found (m,)): `hdlr.perception.edge_search.search_edges` compiled (the gradient
    images gx, gy (h, w, C) of the window at origin, sampled bilinearly; lo / hi the per-sample
    bounds, -inf / inf for none)."""
    m = uv.shape[0]
    N = int(np.ceil(search_px))
    L = 2 * N + 1
    channels = gx.shape[2]
    a_x = np.empty(channels)
    a_y = np.empty(channels)
    s = np.empty(L)
    ok = np.empty(L, dtype=np.bool_)
    offset = np.zeros(m)
    found = np.zeros(m, dtype=np.bool_)
    sigma = distance_sigma * max(search_px, 1e-6)
    for i in range(m):
        nx, ny = normals[i, 0], normals[i, 1]
        for j in range(L):
            k = j - N
            _bilinear(gx, uv[i, 0] + k * nx - origin_x, uv[i, 1] + k * ny - origin_y, a_x)
            _bilinear(gy, uv[i, 0] + k * nx - origin_x, uv[i, 1] + k * ny - origin_y, a_y)
            sn, g2 = 0.0, 0.0
            for ch in range(channels):
                dn = a_x[ch] * nx + a_y[ch] * ny
                sn += dn * dn
                g2 += a_x[ch] * a_x[ch] + a_y[ch] * a_y[ch]
            s[j] = sn
            ok[j] = sn >= min_gradient**2 and sn >= min_direction_cos**2 * g2
        best, best_score = -1, 0.0
        for j in range(1, L - 1):
            k = j - N
            if not (ok[j] and s[j] >= s[j - 1] and s[j] >= s[j + 1] and abs(k) <= search_px
                    and lo[i] <= k <= hi[i]):
                continue
            score = s[j] * np.exp(-0.5 * (k / sigma) ** 2)
            if score > best_score:
                best, best_score = j, score
        if best < 0:
            offset[i] = -N  # numpy's argmax of an all -1 row: the first offset
            continue
        found[i] = True
        a, b, c = np.sqrt(s[best - 1]), np.sqrt(s[best]), np.sqrt(s[best + 1])
        denom = a - 2 * b + c
        delta = 0.5 * (a - c) / denom if abs(denom) > 1e-9 else 0.0
        offset[i] = best - N + min(max(delta, -0.5), 0.5)
    return offset, found
