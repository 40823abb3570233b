"""Compiled (numba) kernels of the fine stage's hot path.

Each numpy call costs ~0.5–1 µs of Python overhead on the 7-element arrays of a tick, which
adds up to tens of microseconds; these kernels do the same arithmetic in one call each, writing
into preallocated arrays. They are compiled once and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _log3(R: np.ndarray, out: np.ndarray) -> None:
    """Rotation vector of ``R`` into ``out`` [rad], accurate near 0 and near π."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    c = min(1.0, max(-1.0, 0.5 * (tr - 1.0)))
    theta = np.arccos(c)
    if theta < 1e-6:
        f = 0.5 + theta * theta / 12.0
        out[0] = f * (R[2, 1] - R[1, 2])
        out[1] = f * (R[0, 2] - R[2, 0])
        out[2] = f * (R[1, 0] - R[0, 1])
    elif theta < np.pi - 1e-4:
        f = theta / (2.0 * np.sin(theta))
        out[0] = f * (R[2, 1] - R[1, 2])
        out[1] = f * (R[0, 2] - R[2, 0])
        out[2] = f * (R[1, 0] - R[0, 1])
    else:  # near π: (R + I) / 2 ≈ a aᵀ; its largest-diagonal column gives a with consistent signs
        k = 0
        for i in range(1, 3):
            if R[i, i] > R[k, k]:
                k = i
        norm = np.sqrt(max(1e-300, (R[k, k] + 1.0) * 0.5))
        for i in range(3):
            out[i] = (R[i, k] + (1.0 if i == k else 0.0)) * 0.5 / norm
        # below π the antisymmetric part fixes the overall sign
        s = out[0] * (R[2, 1] - R[1, 2]) + out[1] * (R[0, 2] - R[2, 0]) + out[2] * (R[1, 0] - R[0, 1])
        sign = -1.0 if s < 0.0 else 1.0
        for i in range(3):
            out[i] *= sign * theta


@njit(cache=True)
def assemble_task(
    J: np.ndarray,  # (6, n) TCP Jacobian, world-aligned [linear; angular]
    T: np.ndarray,  # (4, 4) current TCP pose
    T_ref: np.ndarray,  # (4, 4) reference pose
    twist: np.ndarray,  # (6,) reference twist
    W: np.ndarray,  # (6,) task weights
    K: np.ndarray,  # (6,) feedback gains [1/s]
    reg: float,  # posture + damping weight
    posture_c: float,  # posture weight × gain
    q: np.ndarray,
    nominal: np.ndarray,
    H: np.ndarray,  # out (n, n)
    c: np.ndarray,  # out (n,)
    err: np.ndarray,  # out (6,) pose error [m; rad]
) -> None:
    """Cost of the pose task + posture: ``H = JᵀWJ + reg·I``, ``c = −JᵀW ξ + w_p k_p (q − q_nom)``."""
    n = J.shape[1]
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = T_ref[i, 0] * T[j, 0] + T_ref[i, 1] * T[j, 1] + T_ref[i, 2] * T[j, 2]  # R_ref Rᵀ
        err[i] = T_ref[i, 3] - T[i, 3]
    rot = np.empty(3)
    _log3(R, rot)
    err[3:] = rot
    xi = twist + K * err
    for a in range(n):
        for b in range(a, n):
            s = 0.0
            for r in range(6):
                s += J[r, a] * W[r] * J[r, b]
            H[a, b] = s
            H[b, a] = s
        H[a, a] += reg
        s = 0.0
        for r in range(6):
            s += J[r, a] * W[r] * xi[r]
        c[a] = posture_c * (q[a] - nominal[a]) - s


@njit(cache=True)
def velocity_box(
    q: np.ndarray,
    dq: np.ndarray,
    lo_k: np.ndarray,
    hi_k: np.ndarray,
    k: float,
    v_max: np.ndarray,
    da: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
) -> None:
    """Joint velocity box from position (``k·(lim − q)``), velocity and acceleration limits.

    Position and velocity limits are hard; where the acceleration box does not meet them,
    it is dropped for that joint (the nearest bound of the position/velocity box is used).
    """
    for i in range(q.shape[0]):
        lo_p = max(lo_k[i] - q[i] * k, -v_max[i])
        hi_p = min(hi_k[i] - q[i] * k, v_max[i])
        lo = max(lo_p, dq[i] - da[i])
        hi = min(hi_p, dq[i] + da[i])
        if lo <= hi:
            lb[i], ub[i] = lo, hi
        else:
            lo_p, hi_p = min(lo_p, 0.0), max(hi_p, 0.0)
            lb[i] = min(max(dq[i] - da[i], lo_p), hi_p)
            ub[i] = min(max(dq[i] + da[i], lo_p), hi_p)


@njit(cache=True)
def select_near(
    d: np.ndarray,  # (m,) distances of the active pairs [m]
    active: np.ndarray,  # (m,) their pair indices, ascending
    group: np.ndarray,  # (n_pairs,) link-pair group of each pair; a group's pairs are contiguous
    is_self: np.ndarray,  # (n_pairs,) both objects are robot links
    influence: float,
    per_group: bool,
    out_pairs: np.ndarray,  # out (m,) selected pair indices
    out_d: np.ndarray,  # out (m,)
) -> tuple[int, int, int, float]:
    """Pairs within ``influence``: all of them, or the closest of each group.

    Returns (selected, within influence, self pairs selected, smallest distance).
    """
    count = 0
    near = 0
    n_self = 0
    smallest = np.inf
    last_group = -1
    for i in range(d.shape[0]):
        smallest = min(smallest, d[i])
        if d[i] >= influence:
            continue
        near += 1
        g = group[active[i]]
        if per_group and g == last_group:
            if d[i] < out_d[count - 1]:
                out_d[count - 1] = d[i]
                out_pairs[count - 1] = active[i]
            continue
        out_pairs[count] = active[i]
        out_d[count] = d[i]
        count += 1
        n_self += is_self[active[i]]
        last_group = g
    return count, near, n_self, smallest


@njit(cache=True)
def damper_rows(
    normals: np.ndarray,  # (k, 3) from object 1 to object 2
    p1: np.ndarray,  # (k, 3) witness points on object 1 [m]
    p2: np.ndarray,  # (k, 3) witness points on object 2 (rows of robot–obstacle pairs unused)
    pairs: np.ndarray,  # (k,) pair indices
    is_self: np.ndarray,  # (n_pairs,) object 2 is a robot link
    joint1: np.ndarray,  # (n_pairs,) joint carrying object 1
    joint2: np.ndarray,  # (n_pairs,)
    support: np.ndarray,  # (n_joints, n) 1 where an arm joint moves a joint's body
    J: np.ndarray,  # (6, n) world joint Jacobian columns of the arm [v at origin; ω]
    dist: np.ndarray,
    gain: float,
    safety: float,
    G: np.ndarray,  # out (k, n)
    h: np.ndarray,  # out (k,)
) -> None:
    """Velocity-damper rows ``nᵀ (J_p1 − J_p2) q̇ ≤ γ (d − d_safe)``, with ``J_p = J_v − [p]× J_ω``."""
    k, n = G.shape
    for r in range(k):
        pair = pairs[r]
        nx, ny, nz = normals[r, 0], normals[r, 1], normals[r, 2]
        # (p × n) for the angular part: nᵀ (ω × p) = (p × n) · ω
        ax = p1[r, 1] * nz - p1[r, 2] * ny
        ay = p1[r, 2] * nx - p1[r, 0] * nz
        az = p1[r, 0] * ny - p1[r, 1] * nx
        two = is_self[pair]
        bx = p2[r, 1] * nz - p2[r, 2] * ny
        by = p2[r, 2] * nx - p2[r, 0] * nz
        bz = p2[r, 0] * ny - p2[r, 1] * nx
        s1 = support[joint1[pair]]
        s2 = support[joint2[pair]]
        for j in range(n):
            lin = nx * J[0, j] + ny * J[1, j] + nz * J[2, j]
            g = (lin + ax * J[3, j] + ay * J[4, j] + az * J[5, j]) * s1[j]
            if two:
                g -= (lin + bx * J[3, j] + by * J[4, j] + bz * J[5, j]) * s2[j]
            G[r, j] = g
        h[r] = gain * (dist[r] - safety)
