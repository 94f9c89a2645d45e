"""Compiled (numba) kernels for the 1 ms control loop.

The kinematics kernels have their plain-numpy twins in `hdlr.kinematics`, `resolved_rate_step`
in `ResolvedRateController.step`, and `quintic_evaluate` (of `hdlr.trajectories.QuinticSegment`)
in tests/test_quintic_trajectory.py; the tests check that each pair agrees.
Numba's on-disk cache keeps the compile cost to the first run.
"""

import math

import numpy as np
from numba import njit


@njit(cache=True)
def pose_and_jacobian(q, d, a, alpha, theta_offset, T_6T):
    n = q.shape[0]
    T = np.eye(4)
    axes = np.empty((n, 3))
    origins = np.empty((n, 3))
    Ti = np.zeros((4, 4))
    Ti[3, 3] = 1.0
    for i in range(n):
        for k in range(3):
            axes[i, k] = T[k, 2]
            origins[i, k] = T[k, 3]
        theta = q[i] + theta_offset[i]
        ct, st = math.cos(theta), math.sin(theta)
        ca, sa = math.cos(alpha[i]), math.sin(alpha[i])
        Ti[0, 0], Ti[0, 1], Ti[0, 2], Ti[0, 3] = ct, -st * ca, st * sa, a[i] * ct
        Ti[1, 0], Ti[1, 1], Ti[1, 2], Ti[1, 3] = st, ct * ca, -ct * sa, a[i] * st
        Ti[2, 0], Ti[2, 1], Ti[2, 2], Ti[2, 3] = 0.0, sa, ca, d[i]
        T = T @ Ti
    T_BT = T @ T_6T
    J = np.empty((6, n))
    for i in range(n):
        rx = T_BT[0, 3] - origins[i, 0]
        ry = T_BT[1, 3] - origins[i, 1]
        rz = T_BT[2, 3] - origins[i, 2]
        zx, zy, zz = axes[i, 0], axes[i, 1], axes[i, 2]
        J[0, i], J[1, i], J[2, i] = zx, zy, zz
        J[3, i] = zy * rz - zz * ry
        J[4, i] = zz * rx - zx * rz
        J[5, i] = zx * ry - zy * rx
    return T_BT, J


@njit(cache=True)
def rotation_error(R_BA, R_BD):
    """2 sign(w) vec(quat(R_BD R_BA^T)), as hdlr.kinematics.rotation_error."""
    R = R_BD @ R_BA.T
    trace = R[0, 0] + R[1, 1] + R[2, 2]
    # Shepperd's method: pick the largest of w, x, y, z to divide by.
    if trace > max(R[0, 0], R[1, 1], R[2, 2]):
        s = 2.0 * math.sqrt(1.0 + trace)
        w = 0.25 * s
        x = (R[2, 1] - R[1, 2]) / s
        y = (R[0, 2] - R[2, 0]) / s
        z = (R[1, 0] - R[0, 1]) / s
    elif R[0, 0] >= R[1, 1] and R[0, 0] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        w = (R[2, 1] - R[1, 2]) / s
        x = 0.25 * s
        y = (R[0, 1] + R[1, 0]) / s
        z = (R[0, 2] + R[2, 0]) / s
    elif R[1, 1] >= R[2, 2]:
        s = 2.0 * math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        w = (R[0, 2] - R[2, 0]) / s
        x = (R[0, 1] + R[1, 0]) / s
        y = 0.25 * s
        z = (R[1, 2] + R[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        w = (R[1, 0] - R[0, 1]) / s
        x = (R[0, 2] + R[2, 0]) / s
        y = (R[1, 2] + R[2, 1]) / s
        z = 0.25 * s
    sign = 2.0 if w >= 0.0 else -2.0
    return np.array([sign * x, sign * y, sign * z])


@njit(cache=True)
def resolved_rate_step(q, q_d, T_BT_d, V_BT_d, gains, damping, h, d, a, alpha, theta_offset,
                       T_6T, v_max, q_lower, q_upper):
    """One period of eq:kin3 + eq:kin4: q_d + h J^-1 (V_d + K e), clamped.

    A non-finite input returns q_d unchanged (hold).
    """
    if not (np.isfinite(T_BT_d).all() and np.isfinite(V_BT_d).all() and np.isfinite(q).all()):
        return q_d.copy()
    T_BT, J = pose_and_jacobian(q, d, a, alpha, theta_offset, T_6T)
    e_w = rotation_error(np.ascontiguousarray(T_BT[:3, :3]), np.ascontiguousarray(T_BT_d[:3, :3]))
    x = np.empty(6)
    for k in range(3):
        x[k] = V_BT_d[k] + gains[k] * e_w[k]
        x[3 + k] = V_BT_d[3 + k] + gains[3 + k] * (T_BT_d[k, 3] - T_BT[k, 3])
    JJt = J @ J.T
    for k in range(6):
        JJt[k, k] += damping * damping
    q_dot = J.T @ np.linalg.solve(JJt, x)
    q_next = np.empty_like(q_d)
    for i in range(q_d.shape[0]):
        rate = min(max(q_dot[i], -v_max[i]), v_max[i])
        q_next[i] = min(max(q_d[i] + h * rate, q_lower[i]), q_upper[i])
    return q_next


@njit(cache=True)
def hydraulic_step(u, opening, q_cylinder, decay, v_max, h, q_lower, q_upper):
    """One period of the valve lag and the flow integration; returns (opening, q_cylinder)."""
    n = u.shape[0]
    opening_next = np.empty(n)
    q_next = np.empty(n)
    for i in range(n):
        command = u[i]
        if not math.isfinite(command):
            command = 0.0  # a non-finite command closes the valve
        command = min(max(command, -1.0), 1.0)
        opening_next[i] = decay[i] * opening[i] + (1.0 - decay[i]) * command
        q_next[i] = min(max(q_cylinder[i] + h * v_max[i] * opening_next[i], q_lower[i]), q_upper[i])
    return opening_next, q_next


@njit(cache=True)
def cylinder_torque(q_cylinder, opening, q, v, v_max, q_lower, q_upper, stiffness, damping, effort):
    """Joint torque of a stiff cylinder tracking its flow-integrated position."""
    n = q.shape[0]
    tau = np.empty(n)
    for i in range(n):
        v_cylinder = v_max[i] * opening[i]
        if (q_cylinder[i] <= q_lower[i] and v_cylinder < 0.0) or (
            q_cylinder[i] >= q_upper[i] and v_cylinder > 0.0
        ):
            v_cylinder = 0.0  # at the end stop the cylinder does not move
        force = stiffness[i] * (q_cylinder[i] - q[i]) + damping[i] * (v_cylinder - v[i])
        tau[i] = min(max(force, -effort[i]), effort[i])
    return tau


@njit(cache=True)
def _hat(w):
    K = np.zeros((3, 3))
    K[0, 1], K[0, 2] = -w[2], w[1]
    K[1, 0], K[1, 2] = w[2], -w[0]
    K[2, 0], K[2, 1] = -w[1], w[0]
    return K


@njit(cache=True)
def quintic_evaluate(tau, coefficients, R0):
    """(T_BT 4x4, V [w; v], A [alpha; a]) at time tau into a segment of
    hdlr.trajectories.QuinticSegment (coefficients of `quintic_coefficients`, start rotation R0)."""
    powers = np.empty((3, 6))
    t2 = tau * tau
    t3 = t2 * tau
    powers[0, 0], powers[0, 1], powers[0, 2] = 1.0, tau, t2
    powers[0, 3], powers[0, 4], powers[0, 5] = t3, t2 * t2, t3 * t2
    powers[1, 0], powers[1, 1], powers[1, 2] = 0.0, 1.0, 2.0 * tau
    powers[1, 3], powers[1, 4], powers[1, 5] = 3.0 * t2, 4.0 * t3, 5.0 * t2 * t2
    powers[2, 0], powers[2, 1], powers[2, 2] = 0.0, 0.0, 2.0
    powers[2, 3], powers[2, 4], powers[2, 5] = 6.0 * tau, 12.0 * t2, 20.0 * t3
    y = powers @ coefficients
    theta = y[0, :3].copy()
    angle = math.sqrt(theta[0] ** 2 + theta[1] ** 2 + theta[2] ** 2)
    K = _hat(theta)
    K2 = K @ K
    eye = np.eye(3)
    if angle < 1e-6:
        R = eye + K + 0.5 * K2
        J_l = eye + 0.5 * K + K2 / 6.0
    else:
        R = eye + (math.sin(angle) / angle) * K + ((1 - math.cos(angle)) / angle**2) * K2
        J_l = (eye + ((1 - math.cos(angle)) / angle**2) * K
               + ((angle - math.sin(angle)) / angle**3) * K2)
    T = np.eye(4)
    T[:3, :3] = R @ R0
    T[:3, 3] = y[0, 3:]
    V = np.empty(6)
    A = np.empty(6)
    V[:3] = J_l @ y[1, :3]
    V[3:] = y[1, 3:]
    A[:3] = J_l @ y[2, :3]
    A[3:] = y[2, 3:]
    return T, V, A


@njit(cache=True)
def quantize(values, noise, noise_std, resolution):
    out = np.empty(values.shape[0])
    for i in range(values.shape[0]):
        out[i] = resolution * np.round((values[i] + noise_std * noise[i]) / resolution)
    return out


@njit(cache=True)
def _one_sided_slope(z_here, z_forward, z_backward, forward_ok, backward_ok):
    # The twin of sensor_depth.incidence_cosine's slope(): the step towards the nearer-depth neighbour.
    forward = z_forward - z_here if forward_ok else np.float32(np.inf)
    backward = z_here - z_backward if backward_ok else np.float32(np.inf)
    chosen = forward if abs(forward) <= abs(backward) else backward
    return chosen if np.isfinite(chosen) else np.float32(0.0)


@njit(cache=True)
def incidence_cosine(z, fx, fy, cx, cy):
    """cos of the incidence angle from a float32 depth image (0 = invalid); the twin of
    `hdlr.perception.sensor_depth.incidence_cosine` (tests/test_sensor_model.py checks they agree)."""
    height, width = z.shape
    out = np.zeros((height, width), dtype=np.float32)
    fx32, fy32 = np.float32(fx), np.float32(fy)
    for i in range(height):
        y = (np.float32(i) - np.float32(cy)) / fy32
        for j in range(width):
            here = z[i, j]
            if not here > 0:
                continue
            x = (np.float32(j) - np.float32(cx)) / fx32
            s_u = _one_sided_slope(here, z[i, j + 1] if j + 1 < width else np.float32(0),
                                   z[i, j - 1] if j > 0 else np.float32(0),
                                   j + 1 < width and z[i, j + 1] > 0, j > 0 and z[i, j - 1] > 0)
            s_v = _one_sided_slope(here, z[i + 1, j] if i + 1 < height else np.float32(0),
                                   z[i - 1, j] if i > 0 else np.float32(0),
                                   i + 1 < height and z[i + 1, j] > 0, i > 0 and z[i - 1, j] > 0)
            inverse = np.float32(1.0) / here
            g_u = s_u * inverse * fx32
            g_v = s_v * inverse * fy32
            n_z = np.float32(1.0) + x * g_u + y * g_v
            out[i, j] = np.float32(1.0) / math.sqrt((g_u * g_u + g_v * g_v + n_z * n_z) * (x * x + y * y + 1))
    return out


@njit(cache=True)
def partner_bounds(uv, normals, spacing_px, angle_cos):
    """The edge refinement's search bounds (EdgeRefinementConfig.partner_bounds): per contour sample
    (image points uv, unit normals), half the distance along its normal to the nearest sample of a
    parallel model edge (|n_i . n_j| >= angle_cos) crossing its normal line (within half the sample
    spacing), below (lo <= 0) and above (hi >= 0); -inf / inf where there is none. Its plain-numpy
    twin is in tests/test_edge_refinement.py, which checks they agree."""
    m = uv.shape[0]
    lo = np.full(m, -np.inf)
    hi = np.full(m, np.inf)
    half_spacing = 0.5 * spacing_px
    for i in range(m):
        nx, ny = normals[i, 0], normals[i, 1]
        for j in range(m):
            if j == i or abs(nx * normals[j, 0] + ny * normals[j, 1]) < angle_cos:
                continue
            dx, dy = uv[j, 0] - uv[i, 0], uv[j, 1] - uv[i, 1]
            along = nx * dx + ny * dy
            if abs(-ny * dx + nx * dy) > half_spacing or abs(along) <= 0.25:
                continue
            if along > 0:
                hi[i] = min(hi[i], 0.5 * along)
            else:
                lo[i] = max(lo[i], 0.5 * along)
    return lo, hi
