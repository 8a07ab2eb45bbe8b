"""An independent numpy simulator of the leg in stance, for tests only.

Close-the-loop itself re-simulates with the rapier simulator (``grf_rs.simulate_reference``).
This module is kept as a *second, independent* simulator of the same robot, so that the tests
can run close-the-loop on logs it was not built on (as acceptance does with an independent
simulator and undisclosed effects): a different contact model (the foot held on the ground by a
rolling-contact constraint, Baumgarte-stabilised, instead of rapier's contact solver), a
different integrator (semi-implicit Euler, ``substeps`` per period), its own sine-grid reference
generator and its own implementation of the effects (smoothed Coulomb and viscous joint
friction, guide friction, torque scale, extra base mass, state delay, load-cell lag, encoder
and load-cell noise), plus ``knee_ripple`` (a knee torque ripple ``A sin(20 q2)``, N m), an
effect outside the vocabulary. The hip joints follow the paper's joint-space PD on the inverse
kinematics of a hip-height reference.
"""

from __future__ import annotations

import math

import numpy as np
from grf_train.closeloop.robot import RobotParams
from grf_train.closeloop.signals import lag_filter


def sine_grid_reference(duration: float, dt: float, seed: int = 0, h0: float = 0.36) -> np.ndarray:
    """Desired hip height (m) per sample: sines of varied amplitude/frequency with rests."""
    rng = np.random.default_rng(seed)
    n = int(round(duration / dt))
    h = np.full(n, h0)
    i = int(0.5 / dt)
    while i < n:
        amp = rng.uniform(0.015, 0.04)
        freq = rng.uniform(0.5, 1.6)
        cycles = int(rng.integers(2, 5))
        length = int(round(cycles / freq / dt))
        t = np.arange(min(length, n - i)) * dt
        h[i : i + len(t)] = h0 + amp * np.sin(2 * math.pi * freq * t)
        i += len(t) + int(rng.uniform(0.3, 1.0) / dt)
    return h


def _ik(p: RobotParams, h: float) -> tuple[float, float]:
    c = min(max(h / (p.thigh.length + p.calf.length), -1.0), 1.0)
    q1 = math.acos(c)
    return q1, -2.0 * q1


def simulate_stance(
    p: RobotParams,
    h_ref: np.ndarray,
    dt: float = 0.001,
    effects: dict[str, float] | None = None,
    seed: int = 0,
    substeps: int = 4,
    kp: float = 70.0,
    kd: float = 2.5,
    torque_limit: float = 13.0,
) -> dict[str, np.ndarray]:
    """Simulate the leg tracking ``h_ref`` (hip height above the foot centre, m, per sample).

    Returns the standard log columns plus ``h_d`` and ``grf_true``.
    """
    e = dict(effects or {})
    rng = np.random.default_rng(seed)
    n = len(h_ref)
    l1, l2, r = p.thigh.length, p.calf.length, p.foot_radius
    m0 = p.base_mass + e.get("extra_base_mass", 0.0)
    m1, m2 = p.thigh.mass, p.calf.mass
    a1, a2 = p.thigh.com, p.calf.com
    i1, i2 = p.thigh.inertia, p.calf.inertia
    g = p.gravity
    scale = e.get("torque_scale", 1.0)
    ch, ck = e.get("hip_coulomb", 0.0), e.get("knee_coulomb", 0.0)
    vh, vk = e.get("hip_viscous", 0.0), e.get("knee_viscous", 0.0)
    fg = e.get("guide_friction", 0.0)
    ripple = e.get("knee_ripple", 0.0)  # out of the vocabulary: knee torque ripple A sin(20 q2), N m
    delay = int(round(e.get("state_delay", 0.0) / dt))
    q1, q2 = _ik(p, float(h_ref[0]))
    q = np.array([r + l1 * math.cos(q1) + l2 * math.cos(q1 + q2), q1, q2])
    dq = np.zeros(3)
    h = dt / substeps
    hist_q = [q[1:].copy() for _ in range(delay + 1)]
    hist_dq = [dq[1:].copy() for _ in range(delay + 1)]
    out = {k: np.zeros(n) for k in ("q1", "q2", "dq1", "dq2", "tau1", "tau2", "grf_true")}
    settle = int(0.5 / dt)
    hd_all = np.concatenate([np.full(settle, h_ref[0]), h_ref])
    dhd_all = np.gradient(hd_all, dt)
    kkt = np.zeros((5, 5))
    rhs = np.zeros(5)
    for step in range(len(hd_all)):
        qm, dqm = hist_q[0], hist_dq[0]
        qd1, qd2 = _ik(p, float(hd_all[step]))
        s = math.sin(qd1)
        dqd1 = -dhd_all[step] / ((l1 + l2) * s) if abs(s) > 1e-6 else 0.0
        tau = np.array(
            [kp * (qd1 - qm[0]) + kd * (dqd1 - dqm[0]), kp * (qd2 - qm[1]) + kd * (-2 * dqd1 - dqm[1])]
        )
        tau = np.clip(tau, -torque_limit, torque_limit)
        fz_acc = 0.0
        for _ in range(substeps):
            z, t1, t2 = q
            dz, w1, w2 = dq
            s1, c1 = math.sin(t1), math.cos(t1)
            s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
            w12 = w1 + w2
            # COM Jacobians (columns z, q1, q2)
            j1 = np.array([[0.0, a1 * c1, 0.0], [1.0, a1 * s1, 0.0]])
            j2 = np.array([[0.0, l1 * c1 + a2 * c12, a2 * c12], [1.0, l1 * s1 + a2 * s12, a2 * s12]])
            mm = m1 * j1.T @ j1 + m2 * j2.T @ j2
            mm[0, 0] += m0
            mm[1, 1] += i1 + i2 + p.hip_armature
            mm[1, 2] += i2
            mm[2, 1] += i2
            mm[2, 2] += i2 + p.knee_armature
            vp1 = np.array([-a1 * s1 * w1 * w1, a1 * c1 * w1 * w1])
            vp2 = np.array([-l1 * s1 * w1 * w1 - a2 * s12 * w12 * w12, l1 * c1 * w1 * w1 + a2 * c12 * w12 * w12])
            bias = m1 * j1.T @ vp1 + m2 * j2.T @ vp2
            bias += np.array([(m0 + m1 + m2) * g, g * (m1 * a1 * s1 + m2 * (l1 * s1 + a2 * s12)), g * m2 * a2 * s12])
            fric1 = ch * math.tanh(w1 / 0.01) + vh * w1
            fric2 = ck * math.tanh(w2 / 0.01) + vk * w2 + ripple * math.sin(20.0 * t2)
            gen = np.array([-fg * math.tanh(dz / 0.002), scale * tau[0] - fric1, scale * tau[1] - fric2])
            # contact Jacobian (rows x, z) with rolling sphere
            jc = np.array([[0.0, l1 * c1 + l2 * c12 + r, l2 * c12 + r], [1.0, l1 * s1 + l2 * s12, l2 * s12]])
            # d/dt(Jc) dq
            djx = -(l1 * s1 * w1 * w1 + l2 * s12 * w12 * w12)
            djz = l1 * c1 * w1 * w1 + l2 * c12 * w12 * w12
            vc = jc @ dq
            pos_err_z = z - (l1 * c1 + l2 * c12) - r
            kkt[:3, :3] = mm
            kkt[:3, 3:] = -jc.T
            kkt[3:, :3] = jc
            kkt[3:, 3:] = 0.0
            rhs[:3] = gen - bias
            rhs[3] = -djx - 40.0 * vc[0]
            rhs[4] = -djz - 40.0 * vc[1] - 400.0 * pos_err_z
            sol = np.linalg.solve(kkt, rhs)
            dq = dq + h * sol[:3]
            q = q + h * dq
            fz_acc += sol[4]
        hist_q.append(q[1:].copy())
        hist_dq.append(dq[1:].copy())
        hist_q.pop(0)
        hist_dq.pop(0)
        k = step - settle
        if k >= 0:
            out["q1"][k], out["q2"][k] = qm
            out["dq1"][k], out["dq2"][k] = dqm
            out["tau1"][k], out["tau2"][k] = tau
            out["grf_true"][k] = fz_acc / substeps
    grf = lag_filter(out["grf_true"], e.get("sensor_lag", 0.0), dt)
    if e.get("grf_noise", 0.0) > 0:
        grf = grf + rng.normal(0, e["grf_noise"], n)
    if e.get("encoder_noise", 0.0) > 0:
        out["q1"] = out["q1"] + rng.normal(0, e["encoder_noise"], n)
        out["q2"] = out["q2"] + rng.normal(0, e["encoder_noise"], n)
    out["grf"] = grf
    out["t"] = np.arange(n) * dt
    out["h_d"] = np.asarray(h_ref, float)
    return out


def cubic_reference(duration: float, dt: float, seed: int = 0, lo: float = 0.2, hi: float = 0.4) -> np.ndarray:
    """Desired hip height (m) per sample: rest-to-rest cubic moves between random heights in
    ``[lo, hi]`` (move time 0.4..1.5 s, rest 0.2..0.8 s), starting at rest."""
    rng = np.random.default_rng(seed)
    n = int(round(duration / dt))
    h = np.empty(n)
    cur = 0.5 * (lo + hi)
    i = 0
    hold = int(0.5 / dt)
    h[:hold] = cur
    i = hold
    while i < n:
        to = rng.uniform(lo, hi)
        m = int(round(rng.uniform(0.4, 1.5) / dt))
        s = np.arange(m) / m
        seg = cur + (to - cur) * (3 * s * s - 2 * s**3)
        k = min(m, n - i)
        h[i : i + k] = seg[:k]
        i += k
        r = min(int(round(rng.uniform(0.2, 0.8) / dt)), n - i)
        h[i : i + r] = to
        i += r
        cur = to
    return h


def lifted_reference(p: RobotParams, duration: float, dt: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Joint references ``(q1d, q2d)`` (rad) of the lifted identification motion
    (:func:`grf_train.closeloop.experiments.lifted_sweep`: independent hip and knee multi-sines
    faded in from the rest pose; random phases for ``seed``)."""
    from grf_train.closeloop.experiments import lifted_sweep, sample_joint_multisine

    return sample_joint_multisine(lifted_sweep(p, duration, seed), dt)


def simulate_lifted(
    p: RobotParams,
    q_ref: tuple[np.ndarray, np.ndarray],
    dt: float = 0.001,
    effects: dict[str, float] | None = None,
    seed: int = 0,
    substeps: int = 4,
    kp: float = 70.0,
    kd: float = 2.5,
    torque_limit: float = 13.0,
) -> dict[str, np.ndarray]:
    """Simulate the leg with the carriage held (base fixed, foot in the air) tracking joint
    references ``q_ref`` with the joint PD. Returns the standard columns; ``grf`` is the load
    cell's reading (zero force plus its noise)."""
    e = dict(effects or {})
    rng = np.random.default_rng(seed)
    q1r, q2r = q_ref
    n = len(q1r)
    l1 = p.thigh.length
    m1, m2 = p.thigh.mass, p.calf.mass
    a1, a2 = p.thigh.com, p.calf.com
    i1, i2 = p.thigh.inertia, p.calf.inertia
    g = p.gravity
    scale = e.get("torque_scale", 1.0)
    ch, ck = e.get("hip_coulomb", 0.0), e.get("knee_coulomb", 0.0)
    vh, vk = e.get("hip_viscous", 0.0), e.get("knee_viscous", 0.0)
    ripple = e.get("knee_ripple", 0.0)
    delay = int(round(e.get("state_delay", 0.0) / dt))
    q = np.array([q1r[0], q2r[0]], float)
    dq = np.zeros(2)
    h = dt / substeps
    hist_q = [q.copy() for _ in range(delay + 1)]
    hist_dq = [dq.copy() for _ in range(delay + 1)]
    dq1r, dq2r = np.gradient(q1r, dt), np.gradient(q2r, dt)
    out = {k: np.zeros(n) for k in ("q1", "q2", "dq1", "dq2", "tau1", "tau2")}
    for step in range(n):
        qm, dqm = hist_q[0], hist_dq[0]
        tau = np.array([kp * (q1r[step] - qm[0]) + kd * (dq1r[step] - dqm[0]),
                        kp * (q2r[step] - qm[1]) + kd * (dq2r[step] - dqm[1])])
        tau = np.clip(tau, -torque_limit, torque_limit)
        for _ in range(substeps):
            t1, t2 = q
            w1, w2 = dq
            s1, c1 = math.sin(t1), math.cos(t1)
            s12, c12 = math.sin(t1 + t2), math.cos(t1 + t2)
            w12 = w1 + w2
            # Lagrangian of two links on a fixed hip: point masses plus pitch inertias.
            j1 = np.array([[a1 * c1, 0.0], [a1 * s1, 0.0]])
            j2 = np.array([[l1 * c1 + a2 * c12, a2 * c12], [l1 * s1 + a2 * s12, a2 * s12]])
            mm = m1 * j1.T @ j1 + m2 * j2.T @ j2
            mm += np.array([[i1 + i2 + p.hip_armature, i2], [i2, i2 + p.knee_armature]])
            vp1 = np.array([-a1 * s1 * w1 * w1, a1 * c1 * w1 * w1])
            vp2 = np.array([-l1 * s1 * w1 * w1 - a2 * s12 * w12 * w12, l1 * c1 * w1 * w1 + a2 * c12 * w12 * w12])
            bias = m1 * j1.T @ vp1 + m2 * j2.T @ vp2
            bias += np.array([g * (m1 * a1 * s1 + m2 * (l1 * s1 + a2 * s12)), g * m2 * a2 * s12])
            fric = np.array([ch * math.tanh(w1 / 0.01) + vh * w1,
                             ck * math.tanh(w2 / 0.01) + vk * w2 + ripple * math.sin(20.0 * t2)])
            ddq = np.linalg.solve(mm, scale * tau - fric - bias)
            dq = dq + h * ddq
            q = q + h * dq
        hist_q.append(q.copy())
        hist_dq.append(dq.copy())
        hist_q.pop(0)
        hist_dq.pop(0)
        out["q1"][step], out["q2"][step] = qm
        out["dq1"][step], out["dq2"][step] = dqm
        out["tau1"][step], out["tau2"][step] = tau
    grf = np.zeros(n)
    if e.get("grf_noise", 0.0) > 0:
        grf = grf + rng.normal(0, e["grf_noise"], n)
    if e.get("encoder_noise", 0.0) > 0:
        out["q1"] = out["q1"] + rng.normal(0, e["encoder_noise"], n)
        out["q2"] = out["q2"] + rng.normal(0, e["encoder_noise"], n)
    out["grf"] = grf
    out["t"] = np.arange(n) * dt
    return out
