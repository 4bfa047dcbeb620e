"""Network faults on a running swarm: real OS processes, real SIGKILL, a real zenoh router, real TCP.

Each test runs the plant, the aggregator and 20 agent processes on a router of its own (a one-day run of the
random controller, so a market clears every dispatch step), injects the fault while the run goes on, and
asserts on what the plant recorded (plant --result) and what the bus carried (tests/launch/faults_util.Observer):

* agents killed with SIGKILL (one, then 10 % at once): their buildings run on the plant's substation watchdog
  (the local hysteresis thermostat) and stay within [19, 21] C, the aggregator leaves them out of the clearing,
  fresh agent processes started later take them over through the join queryable and the market resumes;
* the router killed with SIGKILL and a new one started on the same endpoint: every node reconnects by itself
  (zenoh client sessions retry and re-declare their subscribers, queryables and liveliness tokens), agents
  back before the market run their thermostats meanwhile, all come back to the market, the run completes;
* a group of agents in a network namespace whose veth link is taken down, once for less and once for more than
  zenoh's 10 s lease: the plant's watchdog drives their buildings (they can reach neither their valves nor the
  market), the market takes them back when the link returns (after the long cut, over re-opened sessions), the
  run completes. The long cut also shows what it costs the healthy nodes (see that test's docstring).

On a failure, the test's tmp_path holds every node's log, the plant's and the aggregator's records and the
observer's (observer.npz, dhn.records.read_record reads it).

The measured numbers are printed (pytest -n 0 -s) for the README's fault table.
"""
from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from dhn.bus.session import free_tcp_port, wait_listening
from tests.launch.faults_util import (
    NetNs,
    NetNsUnavailable,
    Observer,
    Procs,
    agent_args,
    kill9,
    load,
    marker,
    netns_unavailable,
    run_args,
    spans,
    start_core,
    wait_gone,
    went_away,
)

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_faults")]

N = 20                       # buildings (and agents) of every fault run
REALTIME_CUT = 1440.0       # the network-cut run: 24 dispatch steps per wall second (a day in 60 s)
COMFORT = (19.0, 21.0)       # the band a building on its watchdog must stay in, C
STEPS = 1440                 # dispatch steps of the one-day run (60 s)


def _in_band(lo: float, hi: float) -> bool:
    return COMFORT[0] <= lo and hi <= COMFORT[1]


def _quarter_air(plant_rec: dict, i: int, k0: int, k1: int) -> np.ndarray:
    """Building i's air temperature at the quarter ends falling in steps k0..k1 (the plant's own record;
    quarter q's sample is the state after its last step, i.e. at step 15 (q + 1))."""
    per_q = plant_rec["dispatch_per_q"]
    qs = [q for q in range(plant_rec["air_c"].shape[0]) if k0 <= per_q * (q + 1) <= k1 + 1]
    return plant_rec["air_c"][qs, i].astype(float)


def _finish(procs: Procs, plant, agg, timeout_s: float = 240.0) -> None:
    t = time.monotonic() + timeout_s
    while plant.poll() is None and time.monotonic() < t:
        time.sleep(0.1)
    assert plant.poll() == 0, f"plant exit {plant.poll()}:\n{procs.tail('plant')}"
    agg.wait(60)
    assert agg.returncode == 0, f"aggregator exit {agg.returncode}:\n{procs.tail('aggregator')}"


def _stop(tmp_path, procs: Procs, obs: Observer | None, *sessions) -> None:
    """Close the observer and any other bus sessions, keep the observer's record (tmp_path/observer.npz), stop every
    process: the `finally` of each fault run."""
    for o in (obs, *sessions):
        if o is not None:
            o.close()
    if obs is not None:
        obs.dump(tmp_path / "observer.npz")
    procs.stop_all()


# ---------------------------------------------------------------------------------------------- agents killed
def test_killed_agents_run_on_the_watchdog_and_new_agents_take_over(tmp_path):
    """SIGKILL one agent process, later 10 % of them at once, mid-run; fresh `python -m dhn.agents.node` processes
    started later take the freed buildings over (join queryable) and the market resumes for them."""
    prefix = marker("fk")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs = Procs(tmp_path)
    obs = None
    kills: dict[int, tuple[float, int]] = {}     # building -> (wall, last step seen) at its SIGKILL
    joins: dict[int, tuple[float, float]] = {}   # building -> (new process started, its token seen)
    try:
        procs.start("router", "dhn.launch.router", "--listen", ep, "--run-id", prefix)
        assert wait_listening(ep, 20)
        obs = Observer(ep, prefix)
        plant, agg = start_core(procs, ep, prefix, N)
        procs.start("agents", *agent_args(ep, prefix, "--processes", str(N), "--count", "1"))
        obs.wait(lambda: len(procs.hosted("agents")) == N, 120, "every agent process hosting its building")
        pid_of = {b: pid for pid, b in procs.hosted("agents").items()}

        def kill(buildings):
            k = obs.last_k
            for b in buildings:
                kill9(pid_of[b])
                kills[b] = (time.monotonic(), k)
            obs.wait(lambda: not (set(buildings) & obs.agents_alive()), 30, f"the tokens of {buildings} to go")

        def restart(name, buildings):
            t = time.monotonic()
            for j in range(len(buildings)):
                procs.start(f"{name}{j}", *agent_args(ep, prefix, "--count", "1", "--join-timeout", "60"))
            obs.wait(lambda: set(buildings) <= obs.agents_alive(), 60, f"new agents for {buildings}")
            for b in buildings:
                joins[b] = (t, time.monotonic())

        one, tenth = [2], [7, 13]
        obs.wait_k(100)
        kill(one)
        obs.wait_k(kills[2][1] + 120)
        restart("agent-new-a", one)                # the only free building: 2
        obs.wait_k(obs.last_k + 60)
        kill(tenth)
        obs.wait_k(kills[7][1] + 120)
        restart("agent-new-b", tenth)
        k_back = obs.last_k
        assert k_back < STEPS - 200, f"the run went too fast for the test (step {k_back} at the last rejoin)"
        _finish(procs, plant, agg)
        new_hosts = {}
        for name, _ in procs.procs:
            if name.startswith("agent-new"):
                new_hosts.update({b: name for b in procs.hosted(name).values()})
        time.sleep(0.5)
    finally:
        _stop(tmp_path, procs, obs)
    assert sorted(new_hosts) == sorted(one + tenth), new_hosts
    for name, p in procs.procs:
        if name.startswith("agent-new"):
            assert p.returncode == 0, f"{name} exit {p.returncode}:\n{procs.tail(name)}"
    rec = load(tmp_path / "plant.npz")
    st, agg_st = rec["stats"], load(tmp_path / "aggregator.npz")["stats"]
    assert rec["sim_steps"] == STEPS
    # no bounded wait on a live agent's command: neither on a killed one nor on a newcomer (its token can reach the
    # plant after the readings it never saw went out)
    assert st["steps_without_clearing"] == 0 and st["missing_valves"] == 0 and st["valve_mismatch"] == 0, st
    # a dead agent is not waited for; a newcomer may be, once: its token can reach the aggregator before the readings
    # published just before its subscription did (it never saw them, so its bid never comes: one --bid-timeout)
    assert agg_st["missed_bids"] <= len(new_hosts), agg_st
    rows = []
    dashes = 0
    for b in one + tenth:
        award = obs.award_of(b)
        out = sorted(k for k, c in award.items() if c == "-")
        dashes += len(out)
        sp = spans(out)
        assert len(sp) == 1, (b, sp)                    # one outage per killed building
        k0, k1 = sp[0]
        t_kill, k_kill = kills[b]
        # the clearing drops the dead agent at once; from then on the plant's watchdog drives the building: at
        # most 2 dispatch intervals after the last valve command the agent sent (deferred valve timing: valve k
        # goes out with bid k+1)
        k_cmd = obs.last_valve(b, k0)
        assert k_kill - 2 <= k_cmd and k0 - k_cmd <= 2, (b, k_kill, k_cmd, k0)
        unhosted = spans(obs.unhosted_steps(b))
        assert len(unhosted) == 1 and abs(unhosted[0][0] - k0) <= 2 and abs(unhosted[0][1] - k1) <= 2, (b, unhosted)
        after = [c for k, c in award.items() if k > k1]
        assert after and "-" not in after and len(after) == max(award) - k1, (b, "the market did not resume")
        air = obs.air_of(b, k0, k1 + 1)
        q_air = _quarter_air(rec, b, k0, k1)
        lo, hi = min(air), max(air)
        assert len(air) >= k1 - k0 and _in_band(lo, hi), (b, lo, hi)
        assert q_air.size >= 4 and _in_band(q_air.min(), q_air.max()), (b, q_air)
        rows.append((b, k_kill, k_cmd, k0, k1, k1 - k0 + 1, lo, hi, joins[b][1] - joins[b][0]))
    # every building left without a command was driven by the watchdog, and only those
    assert st["watchdog_valves"] == dashes, (st, dashes)
    s = rec["series"]
    lo_all, hi_all = float(np.nanmin(s["min_air_c"])), float(np.nanmax(s["max_air_c"]))
    assert _in_band(lo_all, hi_all), (lo_all, hi_all)
    print("\nagents killed (SIGKILL), 20 buildings, one agent per process, random controller, 60 s dispatch:")
    for b, k_kill, k_cmd, k0, k1, n, lo, hi, dt_join in rows:
        print(f"  building {b:2d}: killed at step {k_kill} (last valve command: step {k_cmd}), on the watchdog steps "
              f"{k0}..{k1} ({n} intervals), "
              f"air {lo:.2f}..{hi:.2f} C, new agent joined {dt_join:.1f} s after its start")
    print(f"  plant watchdog valves {st['watchdog_valves']} (missing commands of live agents {st['missing_valves']}), "
          f"joins {st['joins']}, all buildings {lo_all:.2f}.."
          f"{hi_all:.2f} C, aggregator missed bids {agg_st['missed_bids']}")
    assert not wait_gone(prefix)


# ---------------------------------------------------------------------------------------------- router restart
def test_router_killed_and_restarted_every_node_reconnects(tmp_path):
    """SIGKILL the router mid-run, start a new one on the same endpoint a few seconds later: the zenoh client
    sessions of every node reconnect by themselves and re-declare what they had declared; an agent that hears the
    plant before the market runs its thermostat meanwhile; all come back to the market; the run completes."""
    from dhn.bus.keys import Keys
    from dhn.bus.session import is_put, open_session
    prefix = marker("fr")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    procs = Procs(tmp_path)
    obs = probe = None
    down_s = 3.0
    seen: dict[str, float] = {}
    try:
        router = procs.start("router", "dhn.launch.router", "--listen", ep, "--run-id", prefix)
        assert wait_listening(ep, 20)
        obs = Observer(ep, prefix)
        plant, agg = start_core(procs, ep, prefix, N, realtime=2880.0)
        procs.start("agents", *agent_args(ep, prefix, "--processes", str(N), "--count", "1"))
        obs.wait_k(200, 120)
        k_kill = obs.last_k
        router.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        router.wait(10)
        time.sleep(down_s)
        procs.start("router2", "dhn.launch.router", "--listen", ep, "--run-id", prefix)
        assert wait_listening(ep, 20)
        t_up = time.monotonic()
        # a fresh session on the new router sees each node's token come back as that node reconnects
        probe = open_session(ep)
        keys = Keys(prefix)

        def on_alive(x):
            if is_put(x):
                seen.setdefault(str(x.key_expr)[len(prefix) + 1:], time.monotonic())
        sub = probe.liveliness().declare_subscriber(keys.alive_all, on_alive, history=True)
        obs.wait(lambda: len(seen) >= N + 2, 60, "every node's liveliness token on the new router")
        t_all = time.monotonic()
        t_market = obs.wait(lambda: any(c[2] == N for k, c in obs.clearings.items() if k > k_kill + 1), 60,
                        "a clearing with every agent's market bid")
        _finish(procs, plant, agg)
        sub.undeclare()
        time.sleep(0.5)
    finally:
        _stop(tmp_path, procs, obs, probe)
    rec = load(tmp_path / "plant.npz")
    st, agg_st = rec["stats"], load(tmp_path / "aggregator.npz")["stats"]
    assert rec["sim_steps"] == STEPS
    with obs.lock:
        clear_ks = sorted(obs.clearings)
        modes = {}
        for (k, _i), m in obs.valves.items():
            modes.setdefault(k, set()).add(m)
    # the outage: steps the plant stepped without a clearing, all in one stretch after the kill
    gaps = [(a, b) for a, b in zip(clear_ks, clear_ks[1:]) if b > a + 1]
    assert len(gaps) == 1 and gaps[0][0] >= k_kill - 1, gaps
    k_last, k_first = gaps[0]
    # the plant's own outage: one contiguous stretch of steps stepped without a clearing, from the kill (the
    # clearing in flight when the router died may reach one session and not the other: the stretch starts within
    # one step of the observer's gap); its length differs from the gap by how much sooner or later each session
    # reconnected, so the two are not compared
    outage = st["steps_without_clearing"]
    first, last = st["first_step_without_clearing"], st["last_step_without_clearing"]
    assert outage >= 10 and last - first + 1 == outage, st
    assert first >= k_kill - 1 and abs(first - (k_last + 1)) <= 1, (st, gaps)
    assert st["valve_mismatch"] == 0, st
    # the agents' failover: an agent back before the market hears readings that relay a stale clearing and runs
    # its thermostat for a step or two; one back after the first clearing never needs to (the order in which the
    # sessions reconnect is zenoh's, so either may happen; the failover itself is test_swarm's). Any thermostat
    # command lies right after the outage, then every agent is back on the market
    thermo = sorted(k for k, m in modes.items() if "thermostat" in m)
    assert not thermo or (k_last < thermo[0] and thermo[-1] <= k_first + 3), (thermo[:5], thermo[-5:], k_last, k_first)
    tail = [k for k in modes if k > k_first + 3]
    assert tail and all(modes[k] == {"market"} for k in tail), "the agents did not return to the market"
    assert set(obs.clearings[max(clear_ks)][1]) <= {"0", "1"}, "an agent is still out of the clearing at the end"
    s = rec["series"]
    lo_all, hi_all = float(np.nanmin(s["min_air_c"])), float(np.nanmax(s["max_air_c"]))
    assert _in_band(lo_all, hi_all), (lo_all, hi_all)
    back = sorted(t - t_up for t in seen.values())
    agents_back = sorted(t - t_up for key, t in seen.items() if key.startswith("alive/tcl/"))
    print(f"\nrouter SIGKILLed at step {k_kill}, new router up {t_up - t_kill:.1f} s later; tokens back "
          f"{back[0]:.1f}..{back[-1]:.1f} s after it (plant {seen['alive/plant'] - t_up:.1f} s, aggregator "
          f"{seen['alive/aggregator'] - t_up:.1f} s, agents median {agents_back[len(agents_back) // 2]:.1f} s), "
          f"all {t_all - t_up:.1f} s, full market {t_market - t_up:.1f} s")
    print(f"  steps without clearing {outage} (observer: none in steps {k_last + 1}..{k_first - 1}), watchdog valves "
          f"{st['watchdog_valves']} (missing commands of live agents {st['missing_valves']}), agent thermostat steps "
          f"{f'{thermo[0]}..{thermo[-1]}' if thermo else 'none'} ({len(thermo)}), all buildings "
          f"{lo_all:.2f}..{hi_all:.2f} C, aggregator missed bids {agg_st['missed_bids']}")
    assert not wait_gone(prefix)


# ---------------------------------------------------------------------------------------------- network cut
@pytest.mark.skipif(netns_unavailable() is not None, reason=str(netns_unavailable()))
def test_agents_cut_off_in_a_network_namespace_fall_back_and_reconnect(tmp_path):
    """5 of the 20 agents run in their own network namespace, joined to the host by a veth pair (the router also
    listens on the host end's address). The link goes down twice: 4 s, shorter than zenoh's lease (10 s: the
    sessions stay up; the aggregator and the plant time out on the silent agents every step), and 22 s, longer (the
    router drops their sessions, their tokens go, the plant drives their buildings on its watchdog; they reconnect
    when the link is back). Both times their buildings stay within [19, 21] C and the market takes them back.

    Measured, not asserted (zenoh 1.10): when the router drops the silent sessions, closing their TCP sockets blocks
    its worker thread for up to 10 s (zenoh's TCP links set SO_LINGER 10 s, and those sockets hold unacknowledged
    data); healthy clients that hear nothing from the router for their 10 s lease drop and reconnect too."""
    prefix = marker("fn")
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    n_ns = 5
    procs = Procs(tmp_path)
    obs = None
    cuts: list[dict] = []
    try:
        ns = NetNs().open()
    except NetNsUnavailable as e:
        pytest.skip(str(e))
    with ns:
        ns_ep = f"tcp/{ns.host_ip}:{port}"
        try:
            procs.start("router", "dhn.launch.router", "--listen", ep, "--listen", ns_ep, "--run-id", prefix)
            assert wait_listening(ep, 20) and wait_listening(ns_ep, 20)
            obs = Observer(ep, prefix)
            plant, agg = start_core(procs, ep, prefix, N, realtime=REALTIME_CUT, agent_timeout_s=0.5,
                                    bid_timeout_s=1.0)
            ns_agents = procs.start("agents-ns", *agent_args(ns_ep, prefix, "--processes", str(n_ns), "--count", "1"),
                                    netns=ns.name)
            obs.wait(lambda: obs.n_agents_alive() == n_ns, 90, "the agents in the namespace")
            cut_off = sorted(obs.agents_alive())
            procs.start("agents", *agent_args(ep, prefix, "--processes", str(N - n_ns), "--count", "1"))

            def back_on_market(after):
                with obs.lock:
                    return any(k > after and all(c[1][i] != "-" for i in cut_off) for k, c in obs.clearings.items())

            for name, down_s, k_at in (("short", 4.0, 150), ("long", 22.0, None)):
                if k_at is not None:
                    obs.wait_k(k_at, 120)
                k_cut, t_cut, e_cut = obs.last_k, time.monotonic(), time.time()
                ns.cut()
                time.sleep(down_s)
                ns.restore()
                t_restore, e_restore, k_restore = time.monotonic(), time.time(), obs.last_k
                t_back = obs.wait(lambda k_restore=k_restore: back_on_market(k_restore)
                                  and set(cut_off) <= obs.agents_alive(),
                                  60, f"the cut-off agents back on the market after the {name} cut")
                cuts.append({"name": name, "k_cut": k_cut, "t_cut": t_cut, "e_cut": e_cut, "t_restore": t_restore,
                             "e_restore": e_restore, "k_restore": k_restore, "t_back": t_back, "k_back": obs.last_k})
                obs.wait_k(obs.last_k + 30, 60)
            assert cuts[-1]["k_back"] < STEPS - 50, "the run ended before the agents came back"
            _finish(procs, plant, agg)
            ns_rc = ns_agents.wait(30)
            time.sleep(0.5)
        finally:
            _stop(tmp_path, procs, obs)
        left_in_ns = ns.pids()
    assert not NetNs.leftovers(ns), "namespace or veth left behind"
    assert not left_in_ns, left_in_ns
    rec = load(tmp_path / "plant.npz")
    st, agg_st = rec["stats"], load(tmp_path / "aggregator.npz")["stats"]
    assert rec["sim_steps"] == STEPS and ns_rc == 0, (rec["sim_steps"], ns_rc, procs.tail("agents-ns"))
    gone = went_away(procs.log("plant"))
    healthy = [b for b in range(N) if b not in cut_off]
    print(f"\nnetwork cut: agents of buildings {cut_off} in namespace {ns.name} ({ns.ns_ip} -> router {ns.host_ip}), "
          f"random controller, realtime x{REALTIME_CUT:.0f}, bid timeout 1 s, agent timeout 0.5 s")
    for c in cuts:
        lo, hi, outs, delays, n_air = 99.0, -99.0, [], [], 0
        for b in cut_off:
            span = obs.off_market(b, c["k_cut"])
            assert span is not None, (c["name"], b, "never left the market, or never came back")
            k0, k_back = span
            assert k_back <= c["k_back"] + 1, (c["name"], b, span, c)
            # out of the clearing at most 2 dispatch intervals after the last valve command it sent
            k_cmd = obs.last_valve(b, k0)
            assert c["k_cut"] - 2 <= k_cmd and k0 - k_cmd <= 2, (c["name"], b, c["k_cut"], k_cmd, k0)
            delays.append(k0 - k_cmd)
            outs.append(k_back - k0)
            air = obs.air_of(b, k0, k_back)
            q_air = _quarter_air(rec, b, k0, k_back - 1)
            n_air += len(air)
            lo, hi = min([lo, *air, *q_air]), max([hi, *air, *q_air])
            # back on the market to the end of the run
            assert "-" not in [a for k, a in obs.award_of(b).items() if k >= k_back and (c["name"] == "long" or
                                                                                       k < cuts[1]["k_cut"])]
        assert _in_band(lo, hi), (c["name"], lo, hi)
        c["outs"] = outs
        router_drop = [(t, who) for t, who, k in gone if c["e_cut"] < t < c["e_restore"] + 5 and who.isdigit()
                       and int(who) in cut_off]
        collateral = sorted({who for t, who, k in gone if c["e_cut"] < t < c["e_restore"] + 5 and
                             (who == "aggregator" or int(who) in healthy)})
        with obs.lock:
            came = [t for t, kind, key in obs.alive_events if kind == "PUT" and c["t_restore"] < t <= c["t_back"]
                    and key.startswith("alive/tcl/") and int(key.rsplit("/", 1)[1]) in cut_off]
        if c["name"] == "short":
            assert not router_drop and not collateral, ("a cut shorter than the lease dropped a session", gone)
            how = "sessions kept (below the 10 s lease)"
        else:
            # longer than the lease: the router drops the silent sessions (with the router's default 10 s lease the
            # plant sees their tokens go before the link is back) and they come back with re-opened sessions (t_back
            # waited for every token). How many steps pass meanwhile depends on how long the router stalls (see the
            # docstring): >= 5 in any case.
            dropped = sorted({int(who) for t, who in router_drop if t < c["e_restore"]})
            assert min(outs) >= 5, outs
            first = f" (first {min(t for t, _ in router_drop) - c['e_cut']:.1f} s after the cut)" if dropped else ""
            back = (f"back {min(came) - c['t_restore']:.1f}..{max(came) - c['t_restore']:.1f} s after the restore"
                    if came else "no token had to come back")
            more = "..." if len(collateral) > 4 else ""
            how = (f"the plant saw {len(dropped)} of their tokens go before the restore{first}, {back}; healthy nodes "
                   f"dropped with them: {len(collateral)} ({', '.join(collateral[:4])}{more})")
        print(f"  {c['name']} cut: link down {c['t_restore'] - c['t_cut']:.1f} s from step {c['k_cut']} (restored at "
              f"step {c['k_restore']}); out of the clearing {max(delays)} steps after the last valve command, for "
              f"{min(outs)}..{max(outs)} steps; {how}; market back {c['t_back'] - c['t_restore']:.1f} s after the "
              f"restore; air of the cut-off buildings {lo:.2f}..{hi:.2f} C ({n_air} readings)")
    s = rec["series"]
    lo_all, hi_all = float(np.nanmin(s["min_air_c"])), float(np.nanmax(s["max_air_c"]))
    assert _in_band(lo_all, hi_all), (lo_all, hi_all)
    # during the short cut (sessions up, nothing from the agents) the plant's watchdog drove the cut-off buildings
    assert st["watchdog_valves"] >= sum(cuts[0]["outs"]), (st, cuts[0]["outs"])
    assert set(obs.clearings[max(obs.clearings)][1]) <= {"0", "1"}, "an agent is out of the clearing at the end"
    print(f"  plant: watchdog valves {st['watchdog_valves']}, missing commands of live agents {st['missing_valves']}, "
          f"steps without clearing {st['steps_without_clearing']}; aggregator: missed bids {agg_st['missed_bids']}, "
          f"late bids {agg_st['late_bids']}; all buildings {lo_all:.2f}..{hi_all:.2f} C")
    assert not wait_gone(prefix)


def test_agents_leave_when_the_plant_is_gone(tmp_path):
    """An agent whose plant dies without a word (SIGKILL: no `done`) leaves after --plant-timeout, exit 4."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    prefix = marker("lv")
    procs = Procs(tmp_path)
    try:
        procs.start("router", "dhn.launch.router", "--listen", ep)
        assert wait_listening(ep, 20)
        run = run_args(ep, prefix, 2)
        plant = procs.start("plant", "dhn.plant_sim.node", *run, "--realtime", "60")
        agg = procs.start("aggregator", "dhn.aggregator.node", *run)
        agents = procs.start("agents", "dhn.agents.node", "--connect", ep, "--prefix", prefix, "--processes", "2",
                             "--plant-timeout", "3")
        time.sleep(8.0)
        assert agents.poll() is None, "the agents left while the plant was alive"
        plant.kill()
        t0 = time.monotonic()
        rc = agents.wait(60)
        waited = time.monotonic() - t0
        print(f"plant SIGKILLed: the agents left {waited:.1f} s later, exit code {rc}")
        assert rc == 4 and 3.0 <= waited < 30.0
        agg.kill()
    finally:
        procs.stop_all()
