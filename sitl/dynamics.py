"""6-DOF rigid body of the hexarotor (NED world, FRD body, quaternion ``[w,x,y,z]``).

Equations (per physics step ``dt``, semi-implicit Euler: rates and velocity first, then
attitude and position with the new ones):

- motors: a first-order lag ``U̇ = (U_cmd − U)/τ_m`` on the wrench U = [T, τ_r, τ_p, τ_y].
  Every motor has the same τ_m and the lag is linear, so lagging U is exactly lagging
  each motor thrust and mixing afterwards (eq. 2.2); it costs 4 updates, not 6.
- forces: thrust ``−T`` along body z; aerodynamic force from the relative airspeed
  ``v_r = Rᵀ(v_wind − v)`` (body): ``F_b,i = ½ρ·CdA_i·|v_r|·v_r,i`` plus rotor drag
  ``k_r·T·(v_r,x, v_r,y, 0)``; gravity ``+g`` on NED z; the equivalent acceleration of
  profile disturbances added as a force ``m·a_eq``.
- rotation: ``J·ω̇ = τ − ω × Jω`` (diagonal J); ``q̇ = ½ q ⊗ (0, ω)``, renormalised.
- ground: the centre of mass never goes below ``ground_z_ned_m``; touching down zeroes
  the velocity and rates and levels the attitude (heading kept); on the ground the body
  rests (static friction) until the net force points up.

The hot loop uses Python floats only (no numpy): a 3-vector op costs tens of ns as
floats and about a microsecond as a small array. :meth:`RigidBody.run` keeps the state in
local variables over a whole call and calls the owner's hook (attitude loop, wind,
sensors) at the steps it asks for, so a plant step of many physics steps loads and
stores the state once.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from sitl.fused import body_steps
from sitl.plant_config import PlantConfig

Vec3 = tuple[float, float, float]
Wrench = tuple[float, float, float, float]

#: ``hook(k, px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, on_ground)`` of
#: :meth:`RigidBody.run`, called before step ``k`` with the state then; it returns
#: ``(next k to be called at, u_cmd, wind_vel_ned, wind_acc_ned)``.
StepHook = Callable[..., tuple[int, Wrench, Vec3, Vec3]]

#: Largest ``|1 − |q|²|`` for which the symmetric loop treats R as orthogonal (the drag
#: formulas then agree to rounding): a few ulps of 1. The loop compares ``e²`` (``e`` the
#: last renormalisation's correction; ``|1 − |q|²| ≈ ¾·e²``) with ``_UNIT_Q_TOL / 0.75``.
_UNIT_Q_TOL = 4.0e-16


def aero_force_frd(
    rel_air_frd_m_s: Vec3,
    thrust_n: float,
    air_density_kg_m3: float,
    body_cda_frd_m2: Vec3,
    rotor_drag_s_m: float,
) -> Vec3:
    """Aerodynamic force (N, FRD) of the relative airspeed ``v_wind − v`` in body axes (m/s).

    ``F_i = ½·ρ·CdA_i·|v_r|·v_r,i + k_r·T·v_r,i`` (the rotor term on body x and y only).
    """
    bx, by, bz = rel_air_frd_m_s
    k = 0.5 * air_density_kg_m3 * math.sqrt(bx * bx + by * by + bz * bz)
    kr = rotor_drag_s_m * thrust_n
    return (
        (k * body_cda_frd_m2[0] + kr) * bx,
        (k * body_cda_frd_m2[1] + kr) * by,
        k * body_cda_frd_m2[2] * bz,
    )


class RigidBody:
    """State and integrator of the hexarotor body; all attributes are floats.

    The vehicle parameters are read at construction.

    Attributes
    ----------
    px, py, pz, vx, vy, vz
        position (m) and velocity (m/s), NED.
    qw, qx, qy, qz
        attitude, body FRD → NED.
    wx, wy, wz
        body rates (rad/s, FRD).
    thrust_n, tau_roll, tau_pitch, tau_yaw
        the wrench the motors produce now (after their lag).
    ax, ay, az
        kinematic acceleration (m/s², NED) of the last step.
    aero_ned_n
        aerodynamic force (N, NED) of the last step.
    on_ground
        resting on the ground.
    symmetric
        equal in-plane drag (CdA_x = CdA_y, the default airframe): :meth:`run` takes
        the loop that needs only the body z axis (see :meth:`_run_symmetric`).
    """

    def __init__(self, cfg: PlantConfig) -> None:
        v, a, s = cfg.vehicle, cfg.aero, cfg.sim
        self.dt_s = s.dt_s
        self.mass_kg = v.mass_kg
        self.inertia = v.inertia_kg_m2
        self.g = s.gravity_m_s2
        self.ground_z = s.ground_z_ned_m
        self.half_rho = 0.5 * a.air_density_kg_m3
        self.cda = a.body_cda_frd_m2
        self.kr = a.rotor_drag_s_m
        self.aero_on = a.air_density_kg_m3 > 0.0 and (max(a.body_cda_frd_m2) > 0.0 or a.rotor_drag_s_m > 0.0)
        self.motor_alpha = 1.0 if v.motor_tau_s <= 0.0 else 1.0 - math.exp(-s.dt_s / v.motor_tau_s)
        self.symmetric = self.cda[0] == self.cda[1]
        x0, y0, z0 = s.initial_position_ned_m
        yaw = math.radians(s.initial_yaw_deg)
        self.reset((x0, y0, min(z0, self.ground_z)), yaw)

    def reset(self, position_ned_m: Vec3, yaw_rad: float = 0.0) -> None:
        """Put the body at rest at ``position_ned_m`` (on the ground if at or below it)."""
        self.px, self.py, self.pz = (float(c) for c in position_ned_m)
        self.vx = self.vy = self.vz = 0.0
        self.qw, self.qx, self.qy, self.qz = math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)
        # e² of the last renormalisation (e its correction; |1 − |q|²| ≈ ¾·e² after it), 0
        # for an exact attitude: part of the state, so the symmetric loop's choice of
        # formula does not depend on how a run is cut into calls
        self._q_renorm_e2 = 0.0
        self.wx = self.wy = self.wz = 0.0
        self.thrust_n = self.tau_roll = self.tau_pitch = self.tau_yaw = 0.0
        self.ax = self.ay = self.az = 0.0
        self.aero_ned_n: Vec3 = (0.0, 0.0, 0.0)
        if self.pz >= self.ground_z:
            self.pz = self.ground_z
            self.on_ground = True
        else:
            self.on_ground = False

    def advance(
        self,
        n: int,
        u_cmd: Wrench,
        wind_vel_ned: Vec3,
        wind_acc_ned: Vec3,
    ) -> None:
        """Integrate ``n`` steps with the commanded wrench and the wind held constant.

        Parameters
        ----------
        n
            number of physics steps of ``dt_s``.
        u_cmd
            commanded (T (N), τ_roll, τ_pitch, τ_yaw (N·m)); the motors lag toward it.
        wind_vel_ned
            air velocity (m/s, NED).
        wind_acc_ned
            equivalent disturbance acceleration (m/s², NED).
        """
        self.run(n, u_cmd, wind_vel_ned, wind_acc_ned)

    def run(
        self,
        n: int,
        u_cmd: Wrench,
        wind_vel_ned: Vec3,
        wind_acc_ned: Vec3,
        hook: StepHook | None = None,
        k0: int = 0,
        k_hook: int = -1,
    ) -> None:
        """Integrate ``n`` steps, numbered ``k0 … k0 + n − 1``, calling ``hook`` on the way.

        Before step ``k_hook`` (if in range) ``hook(k, px, py, pz, vx, vy, vz, qw, qx, qy,
        qz, wx, wy, wz, on_ground)`` is called with the state at that step; it returns the
        next step to be called before and the command and wind from then on:
        ``(k_next, u_cmd, wind_vel_ned, wind_acc_ned)``. Between calls the command and
        the wind are held. The attributes hold the state of the start of the call until
        it returns (a hook gets the state as arguments).

        Parameters
        ----------
        n
            number of physics steps of ``dt_s``.
        u_cmd, wind_vel_ned, wind_acc_ned
            as in :meth:`advance`, until the hook replaces them.
        hook
            the owner's per-step tasks (see :data:`StepHook`), or ``None``.
        k0
            number of the first step (the owner's step counter).
        k_hook
            first step to call ``hook`` before (``-1``: none).
        """
        if hook is None:
            k_hook = -1
        if self.symmetric:
            self._run_symmetric(n, u_cmd, wind_vel_ned, wind_acc_ned, hook, k0, k_hook)
        else:
            self._run_general(n, u_cmd, wind_vel_ned, wind_acc_ned, hook, k0, k_hook)

    def step_consts(self) -> tuple[float, ...]:
        """The constants of :func:`sitl.fused.body_steps` (:data:`sitl.fused.N_BODY` floats),
        from the body's parameters now."""
        dt = self.dt_s
        m = self.mass_kg
        m_inv = 1.0 / m
        jx, jy, jz = self.inertia
        hr = self.half_rho
        cdx, _, cdz = self.cda
        kr = self.kr
        return tuple(float(v) for v in (
            dt, 0.5 * dt, self.motor_alpha, self.ground_z, m, m_inv, self.g, jx, jy, jz,
            1.0 / jx, 1.0 / jy, 1.0 / jz, hr, cdx, cdz, kr, hr * cdx * m_inv, hr * cdz * m_inv,
            kr * m_inv, _UNIT_Q_TOL / 0.75))

    def _run_symmetric(
        self,
        n: int,
        u_cmd: Wrench,
        wind_vel_ned: Vec3,
        wind_acc_ned: Vec3,
        hook: StepHook | None,
        k0: int,
        kh: int,
    ) -> None:
        """:meth:`run` for CdA_x = CdA_y (equal to :meth:`_run_general` up to rounding):
        :func:`sitl.fused.body_steps` (the step and why it needs only the body z axis) between
        the hook's calls."""
        cb = self.step_consts()
        aero = self.aero_on
        tc, rc, pc, yc = u_cmd
        wvx, wvy, wvz = wind_vel_ned
        wax, way, waz = wind_acc_ned
        st = (self.px, self.py, self.pz, self.vx, self.vy, self.vz, self.qw, self.qx, self.qy, self.qz,
              self.wx, self.wy, self.wz, self.thrust_n, self.tau_roll, self.tau_pitch, self.tau_yaw,
              self.ax, self.ay, self.az, self.on_ground, self._q_renorm_e2)
        an: tuple[float, ...] = (0.0, 0.0, 0.0)  # the last step's aerodynamic force (none: zero)
        k = k0
        kend = k0 + n
        while k < kend:
            if k == kh:
                kh, (tc, rc, pc, yc), (wvx, wvy, wvz), (wax, way, waz) = hook(  # type: ignore[misc]
                    k, *st[:13], st[20])
            k1 = kh if k < kh < kend else kend
            out = body_steps(cb, aero, k, k1, tc, rc, pc, yc, wvx, wvy, wvz, wax, way, waz, *st)
            st, an = out[:22], out[22:]
            k = k1
        (self.px, self.py, self.pz, self.vx, self.vy, self.vz, self.qw, self.qx, self.qy, self.qz,
         self.wx, self.wy, self.wz, self.thrust_n, self.tau_roll, self.tau_pitch, self.tau_yaw,
         self.ax, self.ay, self.az, self.on_ground, self._q_renorm_e2) = st
        self.aero_ned_n = an  # type: ignore[assignment]

    # layout: hot path: the body's 1 kHz integration loop with its state in locals (every physics step runs it)
    def _run_general(
        self,
        n: int,
        u_cmd: Wrench,
        wind_vel_ned: Vec3,
        wind_acc_ned: Vec3,
        hook: StepHook | None,
        k0: int,
        kh: int,
    ) -> None:
        """:meth:`run` for any drag (the full rotation matrix every step)."""
        dt = self.dt_s
        al = self.motor_alpha
        tc, rc, pc, yc = u_cmd
        wvx, wvy, wvz = wind_vel_ned
        wax, way, waz = wind_acc_ned
        m_inv = 1.0 / self.mass_kg
        g = self.g
        jx, jy, jz = self.inertia
        jxi, jyi, jzi = 1.0 / jx, 1.0 / jy, 1.0 / jz
        hr = self.half_rho
        cdx, cdy, cdz = self.cda
        kr = self.kr
        aero = self.aero_on
        gz = self.ground_z
        px, py, pz, vx, vy, vz = self.px, self.py, self.pz, self.vx, self.vy, self.vz
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        wx, wy, wz = self.wx, self.wy, self.wz
        th, tr, tp, ty = self.thrust_n, self.tau_roll, self.tau_pitch, self.tau_yaw
        ax, ay, az = self.ax, self.ay, self.az
        on_ground = self.on_ground
        fbx = fby = fbz = 0.0
        r02 = r12 = 0.0
        r22 = 1.0
        r00 = r11 = 1.0
        r01 = r10 = r20 = r21 = 0.0
        for k in range(k0, k0 + n):
            if k == kh:
                kh, (tc, rc, pc, yc), (wvx, wvy, wvz), (wax, way, waz) = hook(  # type: ignore[misc]
                    k, px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, on_ground)
            th += al * (tc - th)
            tr += al * (rc - tr)
            tp += al * (pc - tp)
            ty += al * (yc - ty)
            # rotation matrix body → NED
            xx, yy, zz = qx * qx, qy * qy, qz * qz
            xy, xz, yz = qx * qy, qx * qz, qy * qz
            wxq, wyq, wzq = qw * qx, qw * qy, qw * qz
            r00 = 1.0 - 2.0 * (yy + zz)
            r01 = 2.0 * (xy - wzq)
            r02 = 2.0 * (xz + wyq)
            r10 = 2.0 * (xy + wzq)
            r11 = 1.0 - 2.0 * (xx + zz)
            r12 = 2.0 * (yz - wxq)
            r20 = 2.0 * (xz - wyq)
            r21 = 2.0 * (yz + wxq)
            r22 = 1.0 - 2.0 * (xx + yy)
            if aero:
                ux, uy, uz = wvx - vx, wvy - vy, wvz - vz
                bx = r00 * ux + r10 * uy + r20 * uz
                by = r01 * ux + r11 * uy + r21 * uz
                bz = r02 * ux + r12 * uy + r22 * uz
                kk = hr * math.sqrt(bx * bx + by * by + bz * bz)
                krt = kr * th
                fbx = (kk * cdx + krt) * bx
                fby = (kk * cdy + krt) * by
                fbz = kk * cdz * bz
            fz_b = fbz - th
            ax = (r00 * fbx + r01 * fby + r02 * fz_b) * m_inv + wax
            ay = (r10 * fbx + r11 * fby + r12 * fz_b) * m_inv + way
            az = (r20 * fbx + r21 * fby + r22 * fz_b) * m_inv + g + waz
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
            hdt = 0.5 * dt
            dqw = -(qx * wx + qy * wy + qz * wz) * hdt
            dqx = (qw * wx + qy * wz - qz * wy) * hdt
            dqy = (qw * wy + qz * wx - qx * wz) * hdt
            dqz = (qw * wz + qx * wy - qy * wx) * hdt
            qw += dqw
            qx += dqx
            qy += dqy
            qz += dqz
            # renormalise (first-order: the drift per step is ~1e-8)
            s = 1.5 - 0.5 * (qw * qw + qx * qx + qy * qy + qz * qz)
            qw *= s
            qx *= s
            qy *= s
            qz *= s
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
                yaw = math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
                qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
                ax = ay = az = 0.0
                on_ground = True
        self.px, self.py, self.pz, self.vx, self.vy, self.vz = px, py, pz, vx, vy, vz
        self.qw, self.qx, self.qy, self.qz = qw, qx, qy, qz
        self.wx, self.wy, self.wz = wx, wy, wz
        self.thrust_n, self.tau_roll, self.tau_pitch, self.tau_yaw = th, tr, tp, ty
        self.ax, self.ay, self.az = ax, ay, az
        self.on_ground = on_ground
        self.aero_ned_n = (
            r00 * fbx + r01 * fby + r02 * fbz,
            r10 * fbx + r11 * fby + r12 * fbz,
            r20 * fbx + r21 * fby + r22 * fbz,
        )

    def specific_force_frd(self) -> Vec3:
        """Accelerometer truth ``Rᵀ(a − g·ẑ)`` (m/s², FRD): ``[0, 0, −g]`` at rest."""
        qw, qx, qy, qz = self.qw, self.qx, self.qy, self.qz
        sx, sy, sz = self.ax, self.ay, self.az - self.g
        xx, yy, zz = qx * qx, qy * qy, qz * qz
        xy, xz, yz = qx * qy, qx * qz, qy * qz
        wxq, wyq, wzq = qw * qx, qw * qy, qw * qz
        return (
            (1.0 - 2.0 * (yy + zz)) * sx + 2.0 * (xy + wzq) * sy + 2.0 * (xz - wyq) * sz,
            2.0 * (xy - wzq) * sx + (1.0 - 2.0 * (xx + zz)) * sy + 2.0 * (yz + wxq) * sz,
            2.0 * (xz + wyq) * sx + 2.0 * (yz - wxq) * sy + (1.0 - 2.0 * (xx + yy)) * sz,
        )
