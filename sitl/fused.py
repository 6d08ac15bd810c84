"""The plant's fused physics segment: body, attitude loop and mixer over a run of 1 kHz steps.

:func:`segment` is the one implementation of what :meth:`sitl.plant.Plant._step_fused`
does between the plant's slow Python tasks (wind update, sensor tick, a target leaving
the delay line): operation for operation the general path, every state a scalar argument
and returned in one tuple (the unit tests fly it against the general path bit for bit). It
calls what the general path calls: :func:`body_steps` for the body's steps between
attitude steps (:meth:`sitl.dynamics.RigidBody._run_symmetric` runs it between its owner's
tasks), and :func:`sitl.attitude.rotation_error` and :func:`sitl.attitude.thesis_pid` for
the attitude loop (:meth:`sitl.attitude.AttitudeController.update`).

It is plain Python over floats, so it runs as it is; :func:`compiled` gives the same
function compiled by numba (``njit(cache=True)``: IEEE arithmetic, no fast-math, the
C library's ``atan2``/``sin``/``cos``/``pow`` as CPython calls them, so the numbers are
the same bit for bit, which the unit tests check). The in-process engine uses the
compiled one (``SimCore(compiled_physics=True)``); the SITL server keeps the interpreted
one by default, so that a SITL process start neither imports numba nor loads its cache.

The allocation is one function, :func:`saturate6`, which
:meth:`sitl.allocation.Mixer.allocate_flag` calls too, and the wrench of a saturated
allocation :func:`wrench6` (:meth:`sitl.allocation.Mixer.wrench`): compiled with the
segment, so a vehicle that saturates often (a small τ against a long delay, as sweeps fly
on purpose) stays in the compiled loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

from sitl.attitude import rotation_error, thesis_pid

__all__ = ["N_BODY", "N_PID", "N_STATE", "S_MC", "body_steps", "compiled", "kernel", "saturate6", "segment", "wrench6"]

N_STATE = 53
"""Length of the state part of :func:`segment`'s arguments and result."""
S_MC = 35
"""Index of the six motor commands in the state (then the six lagged thrusts, their step)."""


def saturate6(fmax: float, a0: float, a1: float, a2: float, a3: float, a4: float, a5: float,
              b0: float, b1: float, b2: float, b3: float, b4: float, b5: float,
              c0: float, c1: float, c2: float, c3: float, c4: float, c5: float,
              d0: float, d1: float, d2: float, d3: float, d4: float, d5: float,
              tn: float, tr: float, tp: float, ty: float
              ) -> tuple[float, float, float, float, float, float, bool]:
    """The hexarotor's allocation (:meth:`sitl.allocation.Mixer.allocate_flag` calls it,
    and so does :func:`segment`): motor thrusts ``f = a·T + b·τr + c·τp + d·τy`` (columns
    of the allocation matrix, N), and when one is out of ``[0, fmax]``: the yaw scaled down
    so it does not push a motor out of range on its own, the collective shifted (keeping
    the torques) when the spread fits, then what is still out of range clipped.

    Returns the six thrusts (N) and whether saturation changed them.
    """
    # the roll/pitch/thrust part and the yaw part of each motor
    e0 = a0 * tn + b0 * tr + c0 * tp
    e1 = a1 * tn + b1 * tr + c1 * tp
    e2 = a2 * tn + b2 * tr + c2 * tp
    e3 = a3 * tn + b3 * tr + c3 * tp
    e4 = a4 * tn + b4 * tr + c4 * tp
    e5 = a5 * tn + b5 * tr + c5 * tp
    y0, y1, y2, y3, y4, y5 = d0 * ty, d1 * ty, d2 * ty, d3 * ty, d4 * ty, d5 * ty
    f0, f1, f2, f3, f4, f5 = e0 + y0, e1 + y1, e2 + y2, e3 + y3, e4 + y4, e5 + y5
    if min(f0, f1, f2, f3, f4, f5) >= 0.0 and max(f0, f1, f2, f3, f4, f5) <= fmax:
        return f0, f1, f2, f3, f4, f5, False
    # 1) scale the yaw down so it does not push a motor out of range on its own
    k = 1.0
    for e, y in ((e0, y0), (e1, y1), (e2, y2), (e3, y3), (e4, y4), (e5, y5)):
        if y > 0.0 and e + y > fmax:
            k = min(k, max(0.0, (fmax - e) / y))
        elif y < 0.0 and e + y < 0.0:
            k = min(k, max(0.0, -e / y))
    f0, f1, f2, f3, f4, f5 = e0 + k * y0, e1 + k * y1, e2 + k * y2, e3 + k * y3, e4 + k * y4, e5 + k * y5
    lo = min(f0, f1, f2, f3, f4, f5)
    hi = max(f0, f1, f2, f3, f4, f5)
    # 2) shift the collective (keeps the torques) when the spread fits
    if hi - lo <= fmax:
        if lo < 0.0:
            f0, f1, f2, f3, f4, f5 = f0 - lo, f1 - lo, f2 - lo, f3 - lo, f4 - lo, f5 - lo
        elif hi > fmax:
            s = hi - fmax
            f0, f1, f2, f3, f4, f5 = f0 - s, f1 - s, f2 - s, f3 - s, f4 - s, f5 - s
    # 3) clip what is still out of range
    return (0.0 if f0 < 0.0 else (fmax if f0 > fmax else f0),
            0.0 if f1 < 0.0 else (fmax if f1 > fmax else f1),
            0.0 if f2 < 0.0 else (fmax if f2 > fmax else f2),
            0.0 if f3 < 0.0 else (fmax if f3 > fmax else f3),
            0.0 if f4 < 0.0 else (fmax if f4 > fmax else f4),
            0.0 if f5 < 0.0 else (fmax if f5 > fmax else f5), True)


def wrench6(r10: float, r11: float, r12: float, r13: float, r14: float, r15: float,
            r20: float, r21: float, r22: float, r23: float, r24: float, r25: float,
            r30: float, r31: float, r32: float, r33: float, r34: float, r35: float,
            f0: float, f1: float, f2: float, f3: float, f4: float, f5: float
            ) -> tuple[float, float, float, float]:
    """U = Z·Π of six motor thrusts (N): collective thrust (N) and the roll, pitch and yaw
    torques (N·m) from rows 1-3 of the allocation matrix Z (:meth:`sitl.allocation.Mixer.wrench`
    calls it, and so does :func:`segment` after a saturation)."""
    return (
        f0 + f1 + f2 + f3 + f4 + f5,
        r10 * f0 + r11 * f1 + r12 * f2 + r13 * f3 + r14 * f4 + r15 * f5,
        r20 * f0 + r21 * f1 + r22 * f2 + r23 * f3 + r24 * f4 + r25 * f5,
        r30 * f0 + r31 * f1 + r32 * f2 + r33 * f3 + r34 * f4 + r35 * f5,
    )


N_BODY = 21
"""Length of the body's constants, the first part of :func:`segment`'s (``RigidBody.step_consts``)."""
N_PID = 13
"""Length of the attitude loop's constants (:func:`sitl.attitude.thesis_pid`'s ``cp``), the next part."""


# layout: hot path: the body's 1 kHz integration compiled by numba, every state a local scalar (one loop, no calls)
def body_steps(cb: Any, aero: bool, k: int, k1: int, tc: float, rc: float, pc: float, yc: float,
               wvx: float, wvy: float, wvz: float, wax: float, way: float, waz: float,
               px: float, py: float, pz: float, vx: float, vy: float, vz: float,
               qw: float, qx: float, qy: float, qz: float, wx: float, wy: float, wz: float,
               th: float, tr: float, tp: float, ty: float, ax: float, ay: float, az: float,
               on_ground: bool, en: float) -> tuple[Any, ...]:
    """The rigid body's physics steps ``k`` … ``k1 - 1`` (``k1 > k``) with the command
    ``(tc, rc, pc, yc)`` (N, N·m) and the wind held: the motors' lag, drag, gravity, the
    rotation and the translation, the ground (the one implementation: the general path
    :meth:`sitl.dynamics.RigidBody._run_symmetric` calls it between its owner's tasks,
    :func:`segment` between attitude steps).

    ``cb``: the :data:`N_BODY` constants (``RigidBody.step_consts``). Returns the state in
    the order of the arguments from ``px`` on, then the aerodynamic force (N, NED) of the
    last step.

    With equal in-plane drag (the airframes this runs for) the body drag matrix is
    ``D = a·I + (b − a)·ẑ ẑᵀ`` (a the in-plane coefficient incl. rotor drag, b the vertical
    one), and for a unit quaternion ``R Rᵀ = I``, so the NED drag
    ``R D Rᵀ v_r = a·v_r + (b − a)(ẑ_b·v_r)·ẑ_b`` needs only the body z axis ``ẑ_b`` (R's
    third column), along which the thrust acts too: no full rotation matrix. The
    renormalised quaternion is unit only to ``|1 − |q|²| ≈ ¾·ε²`` (ε the drift of one step,
    ~(ω·dt/2)²); where that exceeds ``tol`` (fast rotation) the step takes the general
    formula, which the residual non-orthogonality of R changes by more than rounding.
    """
    (dt, hdt, al, gz, m, m_inv, g, jx, jy, jz, jxi, jyi, jzi, hr, cdx, cdz, kr, cxm, czm, krm,
     tol) = cb
    sqrt = math.sqrt
    atan2 = math.atan2
    gwaz = g + waz
    zx = zy = ux = uy = uz = a = ea = 0.0
    zz = 1.0
    full = False
    fbx = fby = fbz = 0.0
    r00 = r11 = 1.0
    r01 = r10 = r20 = r21 = 0.0
    while k < k1:
        k += 1
        th += al * (tc - th)
        tr += al * (rc - tr)
        tp += al * (pc - tp)
        ty += al * (yc - ty)
        # body z axis in NED (third column of R)
        zx = 2.0 * (qx * qz + qw * qy)
        zy = 2.0 * (qy * qz - qw * qx)
        zz = 1.0 - 2.0 * (qx * qx + qy * qy)
        if not aero:
            cc = -th * m_inv
            ax = cc * zx + wax
            ay = cc * zy + way
            az = cc * zz + gwaz
        elif en <= tol:
            full = False
            ux = wvx - vx
            uy = wvy - vy
            uz = wvz - vz
            sp = sqrt(ux * ux + uy * uy + uz * uz)
            a = cxm * sp + krm * th
            ea = (czm * sp - a) * (zx * ux + zy * uy + zz * uz)
            cc = ea - th * m_inv
            ax = a * ux + cc * zx + wax
            ay = a * uy + cc * zy + way
            az = a * uz + cc * zz + gwaz
        else:
            # R orthogonal only to more than rounding: the general formula
            full = True
            xy, xz, yz = qx * qy, qx * qz, qy * qz
            wxq, wyq, wzq = qw * qx, qw * qy, qw * qz
            r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
            r01 = 2.0 * (xy - wzq)
            r10 = 2.0 * (xy + wzq)
            r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
            r20 = 2.0 * (xz - wyq)
            r21 = 2.0 * (yz + wxq)
            ux, uy, uz = wvx - vx, wvy - vy, wvz - vz
            bx = r00 * ux + r10 * uy + r20 * uz
            by = r01 * ux + r11 * uy + r21 * uz
            bz = zx * ux + zy * uy + zz * uz
            kk = hr * sqrt(bx * bx + by * by + bz * bz)
            krt = kr * th
            fbx = (kk * cdx + krt) * bx
            fby = (kk * cdx + krt) * by
            fbz = kk * cdz * bz
            fz_b = fbz - th
            ax = (r00 * fbx + r01 * fby + zx * fz_b) * m_inv + wax
            ay = (r10 * fbx + r11 * fby + zy * fz_b) * m_inv + way
            az = (r20 * fbx + r21 * fby + zz * fz_b) * m_inv + g + waz
        if on_ground:
            if az >= 0.0:
                ax = ay = az = 0.0
                continue
            on_ground = False
        # rotation: J ω̇ = τ − ω × Jω
        hx, hy, hz = jx * wx, jy * wy, jz * wz
        wx += (tr - (wy * hz - wz * hy)) * jxi * dt
        wy += (tp - (wz * hx - wx * hz)) * jyi * dt
        wz += (ty - (wx * hy - wy * hx)) * jzi * dt
        # q̇ = ½ q ⊗ (0, ω) (q + (−a)·h is q − a·h exactly)
        nqw = qw - (qx * wx + qy * wy + qz * wz) * hdt
        nqx = qx + (qw * wx + qy * wz - qz * wy) * hdt
        nqy = qy + (qw * wy + qz * wx - qx * wz) * hdt
        qz += (qw * wz + qx * wy - qy * wx) * hdt
        # renormalise (first-order: the drift per step is ~1e-8); 1 + e/2 is 1.5 − |q|²/2
        e = 1.0 - (nqw * nqw + nqx * nqx + nqy * nqy + qz * qz)
        sc = 1.0 + 0.5 * e
        qw = nqw * sc
        qx = nqx * sc
        qy = nqy * sc
        qz *= sc
        en = e * e
        vx += ax * dt
        vy += ay * dt
        vz += az * dt
        px += vx * dt
        py += vy * dt
        pz += vz * dt
        if pz >= gz:
            # touchdown: rest on the ground, level, heading kept
            pz = gz
            vx = vy = vz = 0.0
            wx = wy = wz = 0.0
            yaw = atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
            en = 0.0
            ax = ay = az = 0.0
            on_ground = True
    # the aerodynamic force of the last step (RigidBody.aero_ned_n)
    if full:
        an0 = r00 * fbx + r01 * fby + zx * fbz
        an1 = r10 * fbx + r11 * fby + zy * fbz
        an2 = r20 * fbx + r21 * fby + zz * fbz
    else:
        an0 = (a * ux + ea * zx) * m
        an1 = (a * uy + ea * zy) * m
        an2 = (a * uz + ea * zz) * m
    return (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, th, tr, tp, ty, ax, ay, az,
            on_ground, en, an0, an1, an2)


# layout: hot path: the fused physics segment compiled by numba; scalars in and out, one loop (the general path bit for bit)
def segment(c: Any, n_att: int, aero: bool, armed: bool, k: int, k1: int, na: int,
            n_sens: int, ns: int, sb: Any, sw: float, sx: float, sy: float, sz: float, tn: float,
            wvx: float, wvy: float, wvz: float, wax: float, way: float, waz: float,
            state: tuple[Any, ...]) -> tuple[Any, ...]:
    """Steps ``k`` … ``k1 - 1`` with a fixed target and wind (see the module docstring).

    At each sensor step (``ns``, then every ``n_sens``) the position and velocity are
    written to ``sb`` (six floats a step, a list or a float64 array long enough for the
    sensor steps before ``k1``), for the caller to tick the sensors with afterwards (they
    only record, nothing here reads them).

    Returns ``(k, na, ns, nt, state)``: ``k`` = ``k1``, the next attitude and sensor
    steps, ``nt`` the sensor steps written to ``sb``, and ``state`` (:data:`N_STATE`
    values) as :meth:`sitl.plant.Plant._step_fused` reads it.
    """
    (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, th, tr, tp, ty, ax, ay, az,
     on_ground, en, an0, an1, an2, g0, g1, g2, sr0, sr1, sr2, e0, e1, e2, have_prev,
     m0, m1, m2, m3, m4, m5, f0, f1, f2, f3, f4, f5, mk0, saturated, tc, rc, pc, yc) = state
    # ``c``: a tuple (interpreted) or a float64 array (compiled: the cheaper argument);
    # the body's constants first (body_steps reads them), then the attitude loop's and the mixer's
    cb = c[:N_BODY]
    al = cb[2]
    cp = c[N_BODY:N_BODY + N_PID]
    (fmax, a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, c0, c1, c2, c3, c4, c5, d0_, d1_, d2_, d3_, d4_, d5_,
     max_total, att_decay, motor_tau, z10, z11, z12, z13, z14, z15, z20, z21, z22, z23, z24, z25,
     z30, z31, z32, z33, z34, z35) = c[N_BODY + N_PID:]
    tn_n = t0 = t1 = t2 = 0.0
    nt = 0
    while k < k1:
        if k == ns:
            j = 6 * nt
            sb[j] = px
            sb[j + 1] = py
            sb[j + 2] = pz
            sb[j + 3] = vx
            sb[j + 4] = vy
            sb[j + 5] = vz
            nt += 1
            ns = k + n_sens
        if k == na:
            na = k + n_att
            if armed:
                ex, ey, ez = rotation_error((qw, qx, qy, qz), (sw, sx, sy, sz))
                t0, t1, t2, g0, g1, g2, sr0, sr1, sr2 = thesis_pid(
                    cp, not on_ground, ex, ey, ez, wx, wy, wz, g0, g1, g2, sr0, sr1, sr2, e0, e1, e2, have_prev)
                e0, e1, e2 = ex, ey, ez
                have_prev = True
                # the motors' lag state brought to now
                if k != mk0:
                    steps = k - mk0
                    if steps == n_att or motor_tau > 0.0:
                        dd = att_decay if steps == n_att else (1.0 - al) ** float(steps)
                        f0 = m0 + (f0 - m0) * dd
                        f1 = m1 + (f1 - m1) * dd
                        f2 = m2 + (f2 - m2) * dd
                        f3 = m3 + (f3 - m3) * dd
                        f4 = m4 + (f4 - m4) * dd
                        f5 = m5 + (f5 - m5) * dd
                    else:
                        f0, f1, f2, f3, f4, f5 = m0, m1, m2, m3, m4, m5
                    mk0 = k
                tn_n = tn * max_total
                m0, m1, m2, m3, m4, m5, saturated = saturate6(
                    fmax, a0, a1, a2, a3, a4, a5, b0, b1, b2, b3, b4, b5, c0, c1, c2, c3, c4, c5,
                    d0_, d1_, d2_, d3_, d4_, d5_, tn_n, t0, t1, t2)
                if saturated:
                    tc, rc, pc, yc = wrench6(z10, z11, z12, z13, z14, z15, z20, z21, z22, z23, z24, z25,
                                             z30, z31, z32, z33, z34, z35, m0, m1, m2, m3, m4, m5)
                else:
                    tc, rc, pc, yc = tn_n, t0, t1, t2
        # -- the body's steps to the next sensor or attitude step
        kb = na if na < ns else ns
        if k1 < kb:
            kb = k1
        (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, th, tr, tp, ty, ax, ay, az,
         on_ground, en, an0, an1, an2) = body_steps(
            cb, aero, k, kb, tc, rc, pc, yc, wvx, wvy, wvz, wax, way, waz,
            px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, th, tr, tp, ty, ax, ay, az,
            on_ground, en)
        k = kb
    return (k, na, ns, nt,
            (px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, th, tr, tp, ty, ax, ay, az,
             on_ground, en, an0, an1, an2, g0, g1, g2, sr0, sr1, sr2, e0, e1, e2, have_prev,
             m0, m1, m2, m3, m4, m5, f0, f1, f2, f3, f4, f5, mk0, saturated, tc, rc, pc, yc))


_compiled: Callable[..., tuple[Any, ...]] | None = None


def compiled() -> Callable[..., tuple[Any, ...]]:
    """:func:`segment` compiled by numba (numba imported and the function compiled, or
    loaded from its cache, on the first call; raises ``ImportError`` without numba)."""
    global _compiled
    if _compiled is None:
        import types

        import numba

        # the same segment, its helpers resolved to their compiled forms
        glb = dict(segment.__globals__)
        for helper in (body_steps, rotation_error, saturate6, thesis_pid, wrench6):
            glb[helper.__name__] = numba.njit(cache=True, nogil=True)(helper)
        seg = types.FunctionType(segment.__code__, glb, segment.__name__, segment.__defaults__)
        seg.__qualname__ = segment.__qualname__
        seg.__module__ = segment.__module__
        _compiled = numba.njit(cache=True, nogil=True)(seg)
    return _compiled


def kernel(compiled_if_available: bool = False) -> Callable[..., tuple[Any, ...]]:
    """:func:`segment`, or with ``compiled_if_available`` its compiled form when numba is
    installed (the same numbers either way)."""
    if compiled_if_available:
        try:
            return compiled()
        except ImportError:
            pass
    return segment
