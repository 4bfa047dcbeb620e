"""Numba kernels of one plant step: hydraulics, plug-flow pipe thermal model, substations, buildings.

Pipes are indexed in topological order (a pipe's upstream pipe has a lower index). Each pipe
(supply and return alike) holds its water as a queue of parcels (mass, temperature) in a ring
buffer: each step the parcels cool towards the ground, the inflow enters as one parcel at the
inlet and the same mass leaves at the outlet (plug flow: exact transport delay V/flow, heat loss
(T - T_g)/R_s per metre; the Lagrangian equivalent of Benonysson's node method).
"""
from __future__ import annotations

import math

from numba import njit

CP = 4180.0
RHO = 985.0
NU = 5.0e-7


@njit(cache=True)
def hydraulics(pipe_from, pipe_to, length, diam, area, rough, vmax, bnode, bflow,
               n_nodes, min_dp_pa, node_load, pipe_flow, head):
    """Flows from mass balance, Darcy-Weisbach pressure drops (Swamee-Jain / laminar 64/Re),
    pump head to the most demanding open substation. Returns (pump_head_pa, max v/vmax, n_over)."""
    npipe = pipe_from.shape[0]
    for n in range(n_nodes):
        node_load[n] = 0.0
        head[n] = 0.0
    for b in range(bnode.shape[0]):
        node_load[bnode[b]] += bflow[b]
    for p in range(npipe - 1, -1, -1):
        m = node_load[pipe_to[p]]
        pipe_flow[p] = m
        node_load[pipe_from[p]] += m
    max_ratio = 0.0
    n_over = 0
    for p in range(npipe):
        m = pipe_flow[p]
        v = m / (RHO * area[p])
        r = v / vmax[p]
        if r > max_ratio:
            max_ratio = r
        if r > 1.0:
            n_over += 1
        dp = 0.0
        if v > 0.0:
            re = v * diam[p] / NU
            if re < 2300.0:
                f = 64.0 / re
            else:
                lg = math.log10(rough[p] / 3.7 + 5.74 / re ** 0.9)
                f = 0.25 / (lg * lg)
            dp = f * length[p] / diam[p] * RHO * v * v / 2.0
        # supply and return pipe of the pair carry the same flow: twice the drop
        head[pipe_to[p]] = head[pipe_from[p]] + 2.0 * dp
    pump = 0.0
    for b in range(bnode.shape[0]):
        if bflow[b] > 0.0:
            h = head[bnode[b]] + min_dp_pa
            if h > pump:
                pump = h
    return pump, max_ratio, n_over


@njit(cache=True)
def _decay(pm, pt, head, cnt, p, k, factor, t_ground):
    """Cool every parcel of pipe p towards the ground; return the heat lost, J."""
    lost = 0.0
    i = head[p]
    for _ in range(cnt[p]):
        t_old = pt[p, i]
        t_new = t_ground + (t_old - t_ground) * factor
        lost += pm[p, i] * CP * (t_old - t_new)
        pt[p, i] = t_new
        i += 1
        if i == k:
            i = 0
    return lost


@njit(cache=True)
def _push(pm, pt, head, cnt, p, k, mass, temp):
    """Water enters pipe p at its inlet as one parcel (merged into the newest one if the buffer is full)."""
    if mass <= 0.0:
        return
    if cnt[p] == k:
        j = (head[p] + k - 1) % k
        tot = pm[p, j] + mass
        pt[p, j] = (pm[p, j] * pt[p, j] + mass * temp) / tot
        pm[p, j] = tot
        return
    j = (head[p] + cnt[p]) % k
    pm[p, j] = mass
    pt[p, j] = temp
    cnt[p] += 1


@njit(cache=True)
def _pop(pm, pt, head, cnt, p, k, mass):
    """`mass` leaves pipe p at its outlet; return its mean temperature (front parcel if mass == 0)."""
    if mass <= 0.0 or cnt[p] == 0:
        return pt[p, head[p]]
    need = mass
    acc = 0.0
    last_t = pt[p, head[p]]
    while need > 0.0 and cnt[p] > 0:
        i = head[p]
        last_t = pt[p, i]
        if pm[p, i] <= need:
            acc += pm[p, i] * pt[p, i]
            need -= pm[p, i]
            head[p] = (i + 1) % k
            cnt[p] -= 1
        else:
            acc += need * pt[p, i]
            pm[p, i] -= need
            need = 0.0
    if need > 0.0:  # round-off: the pipe ran dry by a few ulps
        acc += need * last_t
    return acc / mass


@njit(cache=True)
def _peek(pm, pt, head, cnt, p, k, mass, factor, t_ground):
    """Mean temperature of the next `mass` to leave pipe p after this step's cooling (no change)."""
    if cnt[p] == 0:
        return t_ground
    need = mass
    acc = 0.0
    i = head[p]
    t = pt[p, i]
    for _ in range(cnt[p]):
        t = t_ground + (pt[p, i] - t_ground) * factor
        take = pm[p, i] if pm[p, i] < need else need
        acc += take * t
        need -= take
        if need <= 0.0:
            break
        i = (i + 1) % k
    if need > 0.0:
        acc += need * t
    return acc / mass


@njit(cache=True)
def stored_heat_j(pm, pt, head, cnt, k):
    """Heat held by the network water relative to 0 C, J."""
    total = 0.0
    for p in range(pm.shape[0]):
        i = head[p]
        for _ in range(cnt[p]):
            total += pm[p, i] * CP * pt[p, i]
            i = (i + 1) % k
    return total


@njit(cache=True)
def plant_step(dt, t_out, t_ground, t_supply_set, p_max_w,
               # network
               pipe_from, pipe_to, pipe_flow, decay_factor, root_pipes,
               sm, st, shead, scnt, rm, rt, rhead, rcnt,
               node_supply_t, node_return_t, node_mass, node_heat,
               # buildings
               bnode, bflow, ta, tb, th, c_a, c_b, c_h, ua_ab, ua_bo, ua_inf, ua_ha, ua_hx,
               q_air, q_env, b_heat_w, b_return_t, radiant_frac):
    """Advance the network and the buildings by dt seconds with the flows already set.

    Returns (chp_heat_w, supply_temp_c, chp_return_temp_c, pipe_loss_w).
    """
    k = sm.shape[1]
    npipe = pipe_from.shape[0]
    nb = bnode.shape[0]
    m_root = 0.0
    for p in root_pipes:
        m_root += pipe_flow[p]
    for b in range(nb):
        if bnode[b] == 0:
            m_root += bflow[b]
    # CHP: constant supply temperature unless that would exceed its maximum power
    t_sup = t_supply_set
    if m_root > 0.0:
        acc = 0.0
        macc = 0.0
        for p in root_pipes:
            if pipe_flow[p] > 0.0:
                acc += pipe_flow[p] * _peek(rm, rt, rhead, rcnt, p, k, pipe_flow[p] * dt, decay_factor[p], t_ground)
                macc += pipe_flow[p]
        for b in range(nb):
            if bnode[b] == 0 and bflow[b] > 0.0:
                acc += bflow[b] * node_return_t[0]
                macc += bflow[b]
        t_ret_est = acc / macc
        t_lim = t_ret_est + p_max_w / (m_root * CP)
        if t_lim < t_sup:
            t_sup = t_lim
    loss = 0.0
    # supply side, root to leaves
    node_supply_t[0] = t_sup
    for p in range(npipe):
        loss += _decay(sm, st, shead, scnt, p, k, decay_factor[p], t_ground)
        mass = pipe_flow[p] * dt
        _push(sm, st, shead, scnt, p, k, mass, node_supply_t[pipe_from[p]])
        node_supply_t[pipe_to[p]] = _pop(sm, st, shead, scnt, p, k, mass)
    # buildings: backward Euler on the 3-state RC model, substation heat implicit in T_h
    for n in range(node_mass.shape[0]):
        node_mass[n] = 0.0
        node_heat[n] = 0.0
    for b in range(nb):
        ts = node_supply_t[bnode[b]]
        g = 0.0
        m = bflow[b]
        if m > 0.0:
            g = m * CP * (1.0 - math.exp(-ua_hx[b] / (m * CP)))
        a1 = c_a[b] / dt
        b1 = c_b[b] / dt
        h1 = c_h[b] / dt
        gc = ua_ha[b] * (1.0 - radiant_frac)   # emitter -> air (convective part)
        gr = ua_ha[b] * radiant_frac           # emitter -> envelope surfaces (radiant part)
        # symmetric system [a11 a12 a13; a12 a22 a23; a13 a23 a33] [Ta Tb Th] = rhs
        a11 = a1 + ua_inf[b] + ua_ab[b] + gc
        a12 = -ua_ab[b]
        a13 = -gc
        a22 = b1 + ua_ab[b] + ua_bo[b] + gr
        a23 = -gr
        a33 = h1 + gc + gr + g
        r1 = a1 * ta[b] + ua_inf[b] * t_out + q_air[b]
        r2 = b1 * tb[b] + ua_bo[b] * t_out + q_env[b]
        r3 = h1 * th[b] + g * ts
        # Cramer's rule
        c11 = a22 * a33 - a23 * a23
        c12 = a13 * a23 - a12 * a33
        c13 = a12 * a23 - a13 * a22
        det = a11 * c11 + a12 * c12 + a13 * c13
        ta_new = (r1 * c11 + r2 * c12 + r3 * c13) / det
        tb_new = (r1 * c12 + r2 * (a11 * a33 - a13 * a13) + r3 * (a13 * a12 - a11 * a23)) / det
        th_new = (r1 * c13 + r2 * (a12 * a13 - a11 * a23) + r3 * (a11 * a22 - a12 * a12)) / det
        ta[b] = ta_new
        tb[b] = tb_new
        th[b] = th_new
        q = g * (ts - th_new)
        b_heat_w[b] = q
        if m > 0.0:
            tr = ts - q / (m * CP)
            b_return_t[b] = tr
            node_mass[bnode[b]] += m
            node_heat[bnode[b]] += m * tr
        else:
            b_return_t[b] = th_new
    # return side, leaves to root: a node mixes its buildings' returns and its children's pipes
    for p in range(npipe - 1, -1, -1):
        c = pipe_to[p]
        mass = pipe_flow[p] * dt
        loss += _decay(rm, rt, rhead, rcnt, p, k, decay_factor[p], t_ground)
        if node_mass[c] > 0.0:
            node_return_t[c] = node_heat[c] / node_mass[c]
            _push(rm, rt, rhead, rcnt, p, k, mass, node_return_t[c])
        else:
            j = (rhead[p] + rcnt[p] + k - 1) % k
            node_return_t[c] = rt[p, j]
        t_o = _pop(rm, rt, rhead, rcnt, p, k, mass)
        if mass > 0.0:
            node_mass[pipe_from[p]] += pipe_flow[p]
            node_heat[pipe_from[p]] += pipe_flow[p] * t_o
    if node_mass[0] > 0.0:
        node_return_t[0] = node_heat[0] / node_mass[0]
    chp_w = m_root * CP * (t_sup - node_return_t[0])
    return chp_w, t_sup, node_return_t[0], loss / dt
