"""Numba kernels of one plant step: hydraulics, plug-flow pipe thermal model, substations, buildings.

Pipes are indexed in topological order (a pipe's upstream pipe has a lower index). Each pipe
(supply and return alike) holds its water as a queue of parcels (mass, temperature) in its own
ring buffer, a slice `off[p]:off[p + 1]` of one flat array per side, sized from the pipe's water
mass and the least positive flow the scenario's substations can draw, so that no parcel is ever
merged with another (plug flow: transport delay exactly V/flow at every flow down to zero, heat
loss (T - T_g)/R_s per metre; the Lagrangian equivalent of Benonysson's node method).

Cooling is applied to a pipe as a whole: every parcel of pipe p follows the same affine map
T <- T_g + (T - T_g) exp(-dt/tau_p) each step, so a parcel stores `s` with its temperature
`T = fa[p] + fb[p] * s` and the step updates the pipe's frame (fa, fb) only, O(1) per pipe.
On the supply side the water leaving a pipe in one step is passed on to the pipes downstream as
up to SUPPLY_PIECES parcels (split where its temperature jumps most), so a front keeps its exact
position through every node instead of being averaged over a step at each one.
"""
from __future__ import annotations

import math

from numba import njit

CP = 4180.0
RHO = 985.0
NU = 5.0e-7
SUPPLY_PIECES = 2
"""Parcels a supply pipe hands on per step: the step's outflow split at its largest temperature jump."""
RENORM_SCALE = 1e-6
"""A pipe's frame scale fb below which its parcels are rewritten in the plain frame (fa = 0, fb = 1)."""
SPLIT_MIN_K = 1e-9
"""Temperature difference, K, under which a step's outflow is handed on as one parcel."""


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


# ---------------------------------------------------------------------------------------- one pipe
# A side (supply or return) of the network is the arrays
#   pm, ps      (total,)  parcel mass, kg, and temperature in its pipe's frame
#   off         (npipe+1,) pipe p's ring buffer is pm[off[p]:off[p+1]]
#   head, cnt   (npipe,)  index (within the buffer) of the oldest parcel, number of parcels
#   fa, fb      (npipe,)  the pipe's frame: T = fa + fb * ps, C
#   msum, ssum  (npipe,)  sum of pm and of pm * ps over the pipe's parcels (for the heat loss)
#   over        (npipe,)  pushes that found the buffer full (merged into the newest parcel); 0 by design
# A step's push and pop of a pipe are written out in plant_step's loops rather than called: numba counts
# the references of every array handed to a helper, which made per-pipe helper calls ~10x slower.


@njit(cache=True, inline="always")
def _renorm(pm, ps, off, head, cnt, fa, fb, msum, ssum, p):
    """Rewrite pipe p's parcels in the plain frame (fa = 0, fb = 1) and recount its sums."""
    k = off[p + 1] - off[p]
    i = head[p]
    m_tot = 0.0
    s_tot = 0.0
    for _ in range(cnt[p]):
        j = off[p] + i
        ps[j] = fa[p] + fb[p] * ps[j]
        m_tot += pm[j]
        s_tot += pm[j] * ps[j]
        i += 1
        if i == k:
            i = 0
    fa[p] = 0.0
    fb[p] = 1.0
    msum[p] = m_tot
    ssum[p] = s_tot


@njit(cache=True)
def _peek(pm, ps, off, head, cnt, fa, fb, p, mass, factor, t_ground):
    """Mean temperature of the next `mass` to leave pipe p after this step's cooling (no change)."""
    if cnt[p] == 0:
        return t_ground
    k = off[p + 1] - off[p]
    need = mass
    acc = 0.0
    i = head[p]
    t = 0.0
    for _ in range(cnt[p]):
        j = off[p] + i
        t = t_ground + (fa[p] + fb[p] * ps[j] - t_ground) * factor
        take = pm[j] if pm[j] < need else need
        acc += take * t
        need -= take
        if need <= 0.0:
            break
        i = (i + 1) % k
    if need > 0.0:
        acc += need * t
    return acc / mass


@njit(cache=True)
def stored_heat_j(pm, ps, off, head, cnt, fa, fb):
    """Heat held by one side's water relative to 0 C, J (summed parcel by parcel)."""
    total = 0.0
    for p in range(head.shape[0]):
        k = off[p + 1] - off[p]
        i = head[p]
        for _ in range(cnt[p]):
            j = off[p] + i
            total += pm[j] * CP * (fa[p] + fb[p] * ps[j])
            i = (i + 1) % k
    return total


@njit(cache=True)
def plant_step(dt, t_out, t_ground, t_supply_set, p_max_w,
               # network
               pipe_from, pipe_to, pipe_flow, decay_factor, root_pipes, off,
               sm, st, shead, scnt, sfa, sfb, smsum, sssum, sover,
               rm, rt, rhead, rcnt, rfa, rfb, rmsum, rssum, rover,
               sig_n, sig_f, sig_t,
               node_supply_t, node_return_t, node_mass, node_heat,
               # buildings
               bnode, bflow, ta, tb, th, c_a, c_b, c_h, ua_ab, ua_bo, ua_inf, ua_ha, ua_hx,
               q_air, q_env, b_heat_w, b_return_t, radiant_frac):
    """Advance the network and the buildings by dt seconds with the flows already set.

    Returns (chp_heat_w, supply_temp_c, chp_return_temp_c, pipe_loss_w).
    """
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
                acc += pipe_flow[p] * _peek(rm, rt, off, rhead, rcnt, rfa, rfb, p, pipe_flow[p] * dt,
                                            decay_factor[p], t_ground)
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
    # supply side, root to leaves: each node's inflow over the step as up to SUPPLY_PIECES pieces
    node_supply_t[0] = t_sup
    sig_n[0] = 1
    sig_f[0, 0] = 1.0
    sig_t[0, 0] = t_sup
    for p in range(npipe):
        base = off[p]
        k = off[p + 1] - base
        # cooling: the pipe's frame moves, T <- T_g + (T - T_g) f for every parcel
        f = decay_factor[p]
        loss += CP * (1.0 - f) * (sfa[p] * smsum[p] + sfb[p] * sssum[p] - t_ground * smsum[p])
        sfa[p] = t_ground + (sfa[p] - t_ground) * f
        sfb[p] *= f
        if sfb[p] < RENORM_SCALE:
            _renorm(sm, st, off, shead, scnt, sfa, sfb, smsum, sssum, p)
        mass = pipe_flow[p] * dt
        u = pipe_from[p]
        v = pipe_to[p]
        if mass <= 0.0 or scnt[p] == 0:
            t = sfa[p] + sfb[p] * st[base + shead[p]] if scnt[p] > 0 else sfa[p]
            node_supply_t[v] = t
            sig_n[v] = 1
            sig_f[v, 0] = 1.0
            sig_t[v, 0] = t
            continue
        # inflow: the upstream node's pieces, each a parcel (into the newest if of the same temperature)
        for j in range(sig_n[u]):
            mj = sig_f[u, j] * mass
            if mj <= 0.0:
                continue
            sj = (sig_t[u, j] - sfa[p]) / sfb[p]
            smsum[p] += mj
            sssum[p] += mj * sj
            c = scnt[p]
            last = base + (shead[p] + c - 1) % k
            if c > 0 and (st[last] == sj or c == k):
                if st[last] != sj:  # buffer full: cannot happen with pipe_capacity's sizing
                    sover[p] += 1
                    st[last] = (sm[last] * st[last] + mj * sj) / (sm[last] + mj)
                sm[last] += mj
            else:
                i = base + (shead[p] + c) % k
                sm[i] = mj
                st[i] = sj
                scnt[p] = c + 1
        # outflow: pass 1 (read only) the slice's heat in the pipe's frame
        need = mass
        h_tot = 0.0
        i = shead[p]
        last_s = st[base + i]
        for _ in range(scnt[p]):
            last_s = st[base + i]
            take = sm[base + i] if sm[base + i] < need else need
            h_tot += take * last_s
            need -= take
            if need <= 0.0:
                break
            i += 1
            if i == k:
                i = 0
        if need > 0.0:  # round-off: the pipe runs dry by a few ulps
            h_tot += need * last_s
        # pass 2: take the slice, scoring the boundary after each whole parcel by m_l m_r (T_l - T_r)^2
        need = mass
        m_l = 0.0
        h_l = 0.0
        best = 0.0
        best_m = 0.0
        best_h = 0.0
        while need > 0.0 and scnt[p] > 0:
            i = base + shead[p]
            if sm[i] <= need:
                take = sm[i]
                shead[p] = shead[p] + 1 if shead[p] + 1 < k else 0
                scnt[p] -= 1
            else:
                take = need
                sm[i] -= need
            m_l += take
            h_l += take * st[i]
            need -= take
            smsum[p] -= take
            sssum[p] -= take * st[i]
            m_r = mass - m_l
            if need > 0.0 and m_r > 0.0:
                d = h_l / m_l - (h_tot - h_l) / m_r
                score = m_l * m_r * d * d
                if score > best:
                    best = score
                    best_m = m_l
                    best_h = h_l
        t_mean = sfa[p] + sfb[p] * h_tot / mass
        node_supply_t[v] = t_mean
        sig_n[v] = 1
        sig_f[v, 0] = 1.0
        sig_t[v, 0] = t_mean
        if best_m > 0.0:
            m_r = mass - best_m
            t_l = sfa[p] + sfb[p] * best_h / best_m
            t_r = sfa[p] + sfb[p] * (h_tot - best_h) / m_r
            if abs(t_l - t_r) > SPLIT_MIN_K:
                sig_n[v] = 2
                sig_f[v, 0] = best_m / mass
                sig_t[v, 0] = t_l
                sig_f[v, 1] = m_r / mass
                sig_t[v, 1] = t_r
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
        base = off[p]
        k = off[p + 1] - base
        c = pipe_to[p]
        mass = pipe_flow[p] * dt
        f = decay_factor[p]
        loss += CP * (1.0 - f) * (rfa[p] * rmsum[p] + rfb[p] * rssum[p] - t_ground * rmsum[p])
        rfa[p] = t_ground + (rfa[p] - t_ground) * f
        rfb[p] *= f
        if rfb[p] < RENORM_SCALE:
            _renorm(rm, rt, off, rhead, rcnt, rfa, rfb, rmsum, rssum, p)
        if node_mass[c] <= 0.0 or mass <= 0.0:
            # no flow: the node shows the water at the pipe's inlet
            if rcnt[p] > 0:
                node_return_t[c] = rfa[p] + rfb[p] * rt[base + (rhead[p] + rcnt[p] - 1) % k]
            else:
                node_return_t[c] = rfa[p]
            continue
        node_return_t[c] = node_heat[c] / node_mass[c]
        # inflow: one parcel of the node's mixed return water
        sj = (node_return_t[c] - rfa[p]) / rfb[p]
        rmsum[p] += mass
        rssum[p] += mass * sj
        n = rcnt[p]
        last = base + (rhead[p] + n - 1) % k
        if n > 0 and (rt[last] == sj or n == k):
            if rt[last] != sj:  # buffer full: cannot happen with pipe_capacity's sizing
                rover[p] += 1
                rt[last] = (rm[last] * rt[last] + mass * sj) / (rm[last] + mass)
            rm[last] += mass
        else:
            i = base + (rhead[p] + n) % k
            rm[i] = mass
            rt[i] = sj
            rcnt[p] = n + 1
        # outflow: its mean temperature mixes at the upstream node
        need = mass
        acc = 0.0
        last_s = rt[base + rhead[p]]
        while need > 0.0 and rcnt[p] > 0:
            i = base + rhead[p]
            last_s = rt[i]
            if rm[i] <= need:
                take = rm[i]
                rhead[p] = rhead[p] + 1 if rhead[p] + 1 < k else 0
                rcnt[p] -= 1
            else:
                take = need
                rm[i] -= need
            acc += take * last_s
            need -= take
            rmsum[p] -= take
            rssum[p] -= take * last_s
        if need > 0.0:  # round-off: the pipe runs dry by a few ulps
            acc += need * last_s
        t_o = rfa[p] + rfb[p] * acc / mass
        node_mass[pipe_from[p]] += pipe_flow[p]
        node_heat[pipe_from[p]] += pipe_flow[p] * t_o
    if node_mass[0] > 0.0:
        node_return_t[0] = node_heat[0] / node_mass[0]
    chp_w = m_root * CP * (t_sup - node_return_t[0])
    return chp_w, t_sup, node_return_t[0], loss / dt
