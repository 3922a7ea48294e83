"""The plant's hot path: one RK4 step of :func:`.dynamics.derivatives` plus
:func:`.dynamics.contact_events`, specialised for speed, **bit-for-bit** the same numbers.

:func:`.integrator.rk4_step` on :func:`.dynamics.derivatives` is the readable reference
(the physics is written, tested and documented there). This module does the same floating-
point operations in the same order, so a run with the fast path is identical to a run
with the reference to the last bit (``tests/plant_sim/test_fast_step.py`` checks it
against the reference, per step and over whole runs, in every contact mode, with brakes,
wheel lock, lift, touchdown and rollover). What makes it faster, all pure Python:

- the parameters are unpacked once into closure constants (no tuple unpack of
  ModelParams / TireConst, no attribute look-ups per evaluation);
- the three tyres (:func:`.tire.wheel_forces`) and the roll-mode loads
  (:func:`.vertical_loads.roll_acceleration`, :func:`.vertical_loads.lifted_loads`) are
  written out inside the derivative: no calls, no tuples (12 tyre calls per step were
  ~8 % of it);
- the inputs are held over the step (zero-order hold), so cos/sin of delta and the
  brake torques are computed once per step instead of once per stage;
- the stage arithmetic is written out on local floats: no zip, no list per stage;
- heading and position (psi, X, Y) feed nothing back, so they leave the derivative
  function: their RK4 stages (psi' = r, X' = v_x cos psi - v_y sin psi, ...) are
  formed from the stage states of the other variables, exactly as the reference does;
- with all wheels down, the roll states have zero derivatives (the reference adds
  ``h * 0.0``; so does this, once, at the end);
- the contact events read the new state from locals, with the reference's own formula
  for the ground loads (:func:`.vertical_loads.ground_loads`, which differs in rounding
  from the hoisted form inside :func:`.dynamics.derivatives`: both are kept as they are).

If you change the physics, change :mod:`.dynamics` / :mod:`.tire` / :mod:`.vertical_loads`
first, then mirror the change here; the equality tests tell you when the two disagree.
"""
from __future__ import annotations

import math
from typing import Callable

from .dynamics import _W_EPS, CONTACT_LEFT_UP, CONTACT_RIGHT_UP, Inputs, ModelParams

# (new state, new contact mode, rolled over, event, RI): see dynamics.contact_events
StepResult = tuple[list[float], int, bool, "str | None", float]


def make_step(p: ModelParams, h: float) -> Callable[[list[float], Inputs], StepResult]:
    """``step(x, u) -> (x_new, contact, rolled_over, event, ri)``, equal to::

        x_new = rk4_step(derivatives, x, u, p, h)
        contact, rolled_over, event, ri = contact_events(x_new, u.contact, p)
    """
    (m, J, l_f, l_r, b_l, b_r, y_f, R_w, I_wf, I_wr, k_drag, f_r, v_low, brake_gain, w_lt2, c_lt,
     tire_f, tire_r, geo, gl_f0, gl_kx, gl_mg, gl_ky, gl_inv_b, gl_br, gl_bl) = p
    f_mu, f_B_x, f_C_x, f_E_x, f_C_y, f_E_y, f_X_px, f_X_py, _, f_Fz0, f_q, f_k_by = tire_f
    r_mu, r_B_x, r_C_x, r_E_x, r_C_y, r_E_y, r_X_px, r_X_py, _, r_Fz0, r_q, r_k_by = tire_r
    sin, cos, sqrt, atan, atan2 = math.sin, math.cos, math.sqrt, math.atan, math.atan2
    frr = f_r * R_w
    nfrr = -frr
    gain_r = brake_gain * R_w
    W_EPS = _W_EPS
    h2 = 0.5 * h
    h6 = h / 6.0
    # vertical_loads.ground_loads (as contact_events calls it)
    g_m, g_g, g_h, g_l, g_b = geo.m, geo.g, geo.h, geo.l, geo.b
    g_glr = g_g * geo.l_r
    g_mg = g_m * g_g
    g_hm = g_h * g_m
    g_yf, g_bl, g_br = geo.y_f, geo.b_l, geo.b_r
    # roll about the tipping axis (vertical_loads._side, roll_acceleration, lifted_loads),
    # per side (+1 left wheel up, -1 right wheel up): d, I, y_f, lam offset, critical angle
    L = geo.L
    L2 = L * L
    lflL = geo.l_f * g_l
    roll_side = {}
    for side, d, I, yf in ((1, geo.d_left_up, geo.I_left_up, geo.y_f),
                           (-1, geo.d_right_up, geo.I_right_up, -geo.y_f)):
        roll_side[side] = (d, I, lflL + 0.5 * yf * g_b, atan2(d, g_h))

    def deriv(vx, vy, r, wf, wl, wr, phi, phid, axl, ayl, axld, ayld, cd, sd, td_l, td_r, tb_l, tb_r, side,
              d, I_roll, lam0):
        """derivatives() without psi, X, Y and the trivial rows (phi' = phi_dot,
        a_lt' = a_lt_dot): returns (vx', vy', r', w_f', w_rl', w_rr', phi_dot', ax_lt_dot', ay_lt_dot')."""
        if side == 0:
            fzf = gl_f0 - gl_kx * axl
            tlat = (y_f * fzf + gl_ky * ayl) * gl_inv_b
            rear = gl_mg - fzf
            fzl = rear * gl_br - tlat
            fzr = rear * gl_bl + tlat
            if fzf < 0.0:
                fzf = 0.0
            if fzl < 0.0:
                fzl = 0.0
            if fzr < 0.0:
                fzr = 0.0
            dphid = 0.0
        else:
            theta = phi * side
            theta_d = phid * side
            ay_ = ayl if side > 0 else -ayl
            c = cos(theta)
            s_ = sin(theta)
            s = d * c - g_h * s_
            z = d * s_ + g_h * c
            a_n = (ay_ * g_l - 0.5 * axl * g_b) / L
            thdd = g_m * (a_n * z - g_g * s) / I_roll
            gz = g_g + thdd * s - theta_d * theta_d * z
            if gz <= 1e-6:
                fzf = fzl = fzr = 0.0
            else:
                lam = (lam0 + z * (axl * g_l + 0.5 * ay_ * g_b) / gz) / L2
                lam = 0.0 if lam < 0.0 else (1.0 if lam > 1.0 else lam)
                n = g_m * gz
                fz_other = n * lam
                fzf = n - fz_other
                if side > 0:
                    fzl, fzr = 0.0, fz_other
                else:
                    fzl, fzr = fz_other, 0.0
            dphid = thdd * side

        vxf = vx - r * y_f
        vyf = vy + r * l_f
        vxw = vxf * cd + vyf * sd
        vyw = vyf * cd - vxf * sd
        # front tyre (tire.wheel_forces)
        if fzf <= 0.0:
            fxw = fyw = 0.0
        else:
            den = vxw if vxw > 0.0 else -vxw
            if den < v_low:
                den = v_low
            B_y = f_k_by * (1.0 + f_q * (1.0 - fzf / f_Fz0))
            if B_y < 1e-9:
                B_y = 1e-9
            sx = f_B_x * ((wf * R_w - vxw) / den) / f_X_px
            sy = B_y * atan(-vyw / den) / f_X_py
            rho = sqrt(sx * sx + sy * sy)
            D = f_mu * fzf
            if rho < 1e-9:
                fxw = D * f_C_x * f_X_px * sx
                fyw = D * f_C_y * f_X_py * sy
            else:
                ux = rho * f_X_px
                uy = rho * f_X_py
                k = D / rho
                if f_E_y == 0.0:
                    fyw = k * sin(f_C_y * atan(uy)) * sy
                else:
                    fyw = k * sin(f_C_y * atan(uy - f_E_y * (uy - atan(uy)))) * sy
                fxw = k * sin(f_C_x * atan(ux - f_E_x * (ux - atan(ux)))) * sx
        fxf = fxw * cd - fyw * sd
        fyf = fxw * sd + fyw * cd
        vyr = vy - r * l_r
        vxl = vx - r * b_l
        # rear-left tyre (tire.wheel_forces)
        if fzl <= 0.0:
            fxl = fyl = 0.0
        else:
            den = vxl if vxl > 0.0 else -vxl
            if den < v_low:
                den = v_low
            B_y = r_k_by * (1.0 + r_q * (1.0 - fzl / r_Fz0))
            if B_y < 1e-9:
                B_y = 1e-9
            sx = r_B_x * ((wl * R_w - vxl) / den) / r_X_px
            sy = B_y * atan(-vyr / den) / r_X_py
            rho = sqrt(sx * sx + sy * sy)
            D = r_mu * fzl
            if rho < 1e-9:
                fxl = D * r_C_x * r_X_px * sx
                fyl = D * r_C_y * r_X_py * sy
            else:
                ux = rho * r_X_px
                uy = rho * r_X_py
                k = D / rho
                if r_E_y == 0.0:
                    fyl = k * sin(r_C_y * atan(uy)) * sy
                else:
                    fyl = k * sin(r_C_y * atan(uy - r_E_y * (uy - atan(uy)))) * sy
                fxl = k * sin(r_C_x * atan(ux - r_E_x * (ux - atan(ux)))) * sx
        vxr = vx + r * b_r
        # rear-right tyre (tire.wheel_forces)
        if fzr <= 0.0:
            fxr = fyr = 0.0
        else:
            den = vxr if vxr > 0.0 else -vxr
            if den < v_low:
                den = v_low
            B_y = r_k_by * (1.0 + r_q * (1.0 - fzr / r_Fz0))
            if B_y < 1e-9:
                B_y = 1e-9
            sx = r_B_x * ((wr * R_w - vxr) / den) / r_X_px
            sy = B_y * atan(-vyr / den) / r_X_py
            rho = sqrt(sx * sx + sy * sy)
            D = r_mu * fzr
            if rho < 1e-9:
                fxr = D * r_C_x * r_X_px * sx
                fyr = D * r_C_y * r_X_py * sy
            else:
                ux = rho * r_X_px
                uy = rho * r_X_py
                k = D / rho
                if r_E_y == 0.0:
                    fyr = k * sin(r_C_y * atan(uy)) * sy
                else:
                    fyr = k * sin(r_C_y * atan(uy - r_E_y * (uy - atan(uy)))) * sy
                fxr = k * sin(r_C_x * atan(ux - r_E_x * (ux - atan(ux)))) * sx

        tn = (nfrr * fzf if wf >= W_EPS else nfrr * fzf * (wf / W_EPS)) - fxw * R_w
        dwf = tn / I_wf if (wf > 0.0 or tn > 0.0) else 0.0
        tn = td_l - (frr * fzl if wl >= W_EPS else frr * fzl * (wl / W_EPS)) - fxl * R_w
        dwl = (tn - tb_l) / I_wr if (wl > 0.0 or tn > tb_l) else 0.0
        tn = td_r - (frr * fzr if wr >= W_EPS else frr * fzr * (wr / W_EPS)) - fxr * R_w
        dwr = (tn - tb_r) / I_wr if (wr > 0.0 or tn > tb_r) else 0.0

        kd = k_drag * sqrt(vx * vx + vy * vy)
        fy_rear = fyl + fyr
        ax = (fxf + (fxl + fxr) - kd * vx) / m
        ay = (fyf + fy_rear - kd * vy) / m
        mz = l_f * fyf - y_f * fxf - l_r * fy_rear + (b_r * fxr - b_l * fxl)
        return (ax + r * vy, ay - r * vx, mz / J, dwf, dwl, dwr, dphid,
                w_lt2 * (ax - axl) - c_lt * axld, w_lt2 * (ay - ayl) - c_lt * ayld)

    def step(x: list[float], u: Inputs) -> StepResult:
        vx, vy, r, psi, X, Y, wf, wl, wr, phi, phid, axl, ayl, axld, ayld = x
        delta, td_l, td_r, pb_l, pb_r, contact = u
        side = 0 if contact == 0 else (1 if contact > 0 else -1)
        d, I_roll, lam0, crit = roll_side[side] if side else (0.0, 0.0, 0.0, 0.0)
        cd = cos(delta)
        sd = sin(delta)
        tb_l = gain_r * pb_l if pb_l > 0.0 else 0.0
        tb_r = gain_r * pb_r if pb_r > 0.0 else 0.0

        # stage 1
        a1, b1, c1, e1, f1, g1, i1, j1, k1 = deriv(vx, vy, r, wf, wl, wr, phi, phid, axl, ayl, axld, ayld,
                                                   cd, sd, td_l, td_r, tb_l, tb_r, side, d, I_roll, lam0)
        cp = cos(psi)
        sp = sin(psi)
        X1 = vx * cp - vy * sp
        Y1 = vx * sp + vy * cp
        # stage 2 (state x + h/2 k1)
        vx2 = vx + h2 * a1
        vy2 = vy + h2 * b1
        r2 = r + h2 * c1
        phid2 = phid + h2 * i1
        axld2 = axld + h2 * j1
        ayld2 = ayld + h2 * k1
        a2, b2, c2, e2, f2, g2, i2, j2, k2 = deriv(
            vx2, vy2, r2, wf + h2 * e1, wl + h2 * f1, wr + h2 * g1, phi + h2 * phid, phid2,
            axl + h2 * axld, ayl + h2 * ayld, axld2, ayld2,
            cd, sd, td_l, td_r, tb_l, tb_r, side, d, I_roll, lam0)
        psi_s = psi + h2 * r
        cp = cos(psi_s)
        sp = sin(psi_s)
        X2 = vx2 * cp - vy2 * sp
        Y2 = vx2 * sp + vy2 * cp
        # stage 3 (x + h/2 k2)
        vx3 = vx + h2 * a2
        vy3 = vy + h2 * b2
        r3 = r + h2 * c2
        phid3 = phid + h2 * i2
        axld3 = axld + h2 * j2
        ayld3 = ayld + h2 * k2
        a3, b3, c3, e3, f3, g3, i3, j3, k3 = deriv(
            vx3, vy3, r3, wf + h2 * e2, wl + h2 * f2, wr + h2 * g2, phi + h2 * phid2, phid3,
            axl + h2 * axld2, ayl + h2 * ayld2, axld3, ayld3,
            cd, sd, td_l, td_r, tb_l, tb_r, side, d, I_roll, lam0)
        psi_s = psi + h2 * r2
        cp = cos(psi_s)
        sp = sin(psi_s)
        X3 = vx3 * cp - vy3 * sp
        Y3 = vx3 * sp + vy3 * cp
        # stage 4 (x + h k3)
        vx4 = vx + h * a3
        vy4 = vy + h * b3
        r4 = r + h * c3
        phid4 = phid + h * i3
        axld4 = axld + h * j3
        ayld4 = ayld + h * k3
        a4, b4, c4, e4, f4, g4, i4, j4, k4 = deriv(
            vx4, vy4, r4, wf + h * e3, wl + h * f3, wr + h * g3, phi + h * phid3, phid4,
            axl + h * axld3, ayl + h * ayld3, axld4, ayld4,
            cd, sd, td_l, td_r, tb_l, tb_r, side, d, I_roll, lam0)
        psi_s = psi + h * r3
        cp = cos(psi_s)
        sp = sin(psi_s)
        X4 = vx4 * cp - vy4 * sp
        Y4 = vx4 * sp + vy4 * cp

        # combination x + h/6 (k1 + 2 (k2 + k3) + k4), and contact_events' clamps
        wf = wf + h6 * (e1 + 2.0 * (e2 + e3) + e4)
        wl = wl + h6 * (f1 + 2.0 * (f2 + f3) + f4)
        wr = wr + h6 * (g1 + 2.0 * (g2 + g3) + g4)
        if wf < 0.0:
            wf = 0.0
        if wl < 0.0:
            wl = 0.0
        if wr < 0.0:
            wr = 0.0
        axl = axl + h6 * (axld + 2.0 * (axld2 + axld3) + axld4)
        ayl = ayl + h6 * (ayld + 2.0 * (ayld2 + ayld3) + ayld4)
        # all wheels down: phi' = 0 in every stage (the reference adds h/6 * 0.0)
        phi = phi + h6 * (phid + 2.0 * (phid2 + phid3) + phid4) if side else phi + 0.0
        phid = phid + h6 * (i1 + 2.0 * (i2 + i3) + i4)
        x_new = [vx + h6 * (a1 + 2.0 * (a2 + a3) + a4),
                 vy + h6 * (b1 + 2.0 * (b2 + b3) + b4),
                 r + h6 * (c1 + 2.0 * (c2 + c3) + c4),
                 psi + h6 * (r + 2.0 * (r2 + r3) + r4),
                 X + h6 * (X1 + 2.0 * (X2 + X3) + X4),
                 Y + h6 * (Y1 + 2.0 * (Y2 + Y3) + Y4),
                 wf, wl, wr, phi, phid, axl, ayl,
                 axld + h6 * (j1 + 2.0 * (j2 + j3) + j4),
                 ayld + h6 * (k1 + 2.0 * (k2 + k3) + k4)]

        # contact events (dynamics.contact_events)
        if side == 0:
            fzf = g_m * (g_glr - g_h * axl) / g_l
            rear = g_mg - fzf
            t = (g_yf * fzf + g_hm * ayl) / g_b
            fzl = rear * g_br / g_b - t
            fzr = rear * g_bl / g_b + t
            if fzl < 0.0 and fzl <= fzr:
                return x_new, CONTACT_LEFT_UP, False, "lift_left", -1.0
            if fzr < 0.0:
                return x_new, CONTACT_RIGHT_UP, False, "lift_right", 1.0
            return x_new, 0, False, None, (fzl - fzr) / (fzl + fzr)
        theta = phi * side
        if theta <= 0.0:
            x_new[9] = 0.0
            x_new[10] = 0.0
            fzf = g_m * (g_glr - g_h * axl) / g_l
            rear = g_mg - fzf
            t = (g_yf * fzf + g_hm * ayl) / g_b
            fzl = rear * g_br / g_b - t
            fzr = rear * g_bl / g_b + t
            fzl, fzr = max(fzl, 0.0), max(fzr, 0.0)
            return x_new, 0, False, "touchdown", (fzl - fzr) / (fzl + fzr) if fzl + fzr > 0 else 0.0
        return x_new, contact, theta >= crit, None, -float(side)

    return step
