"""How the commands print their results (the human-readable text; ``--json`` prints the
summaries as they are)."""

from __future__ import annotations

import math
import sys


from ..model.estimators import EVENT_LABELS, EVENT_STRATEGIES


def _estimate_result(robots, strategy, *, declared, estimate, value, step, last,
                     last_value) -> dict:
    """The keys of ``estimate --json`` that say what was counted, named so that they cannot
    be misread: whether the vertex robot's stopping rule declared a count (``declared``), the
    count it declared and when (``declared_estimate``, ``declared_value``, ``declared_step``)
    and whether that is the chain's size (``declared_right``, null when nothing was
    declared); and the rounded estimate at the end of the run whether declared or not
    (``last_estimate``, ``last_estimate_value``, ``last_estimate_right``)."""
    def real(x):
        return float(x) if x is not None and math.isfinite(x) else None

    return {"robots": robots, "strategy": strategy, "declared": bool(declared),
            "declared_estimate": estimate if declared else None,
            "declared_value": real(value) if declared else None,
            "declared_step": int(step) if declared else None,
            "declared_right": (estimate == robots) if declared else None,
            "last_estimate": last, "last_estimate_value": real(last_value),
            "last_estimate_right": last == robots}


def _print_estimate(result, est, sigma, delta, max_steps) -> None:
    """The human-readable report of one chain's estimation."""
    robots, dt, rho = result["robots"], result["dt"], result["spectral_radius"]
    stopped = -1 if result["declared_step"] is None else result["declared_step"]
    settled = -1 if result["settled_step"] is None else result["settled_step"]
    value, final_ratio = result["declared_value"], float(est.ratio[-1, 0])
    if rho is None:
        print(f"chain of {robots} robots ({robots - 1} move), strategy {result['strategy']}: "
              f"{EVENT_LABELS[result['strategy']]}")
    else:
        print(f"chain of {robots} robots ({robots - 1} move), strategy {result['strategy']} "
              f"(sigma={sigma}), alpha*dt = {delta:g}")
    if result["declared"]:
        print(f"estimate: {result['declared_estimate']}  (declared final at step {stopped}, "
              f"t = {stopped * dt:.4g} s; real value {value:.6f})"
              + ("" if result["declared_right"] else f"  WRONG: the chain has {robots}"))
    elif result["last_estimate"] is None:
        print(f"estimate: none declared within {max_steps} steps, and the measured ratio "
              "never gave a finite estimate")
    else:
        print(f"estimate: none declared (the stopping rule never fired within {max_steps} "
              f"steps); the last value rounds to {result['last_estimate']} "
              f"({result['last_estimate_value']:.6f}, "
              + ("right)" if result["last_estimate_right"] else "wrong)"))
    if settled >= 0:
        print(f"rounded estimate equals {robots} from step {settled} (t = {settled * dt:.4g} s) "
              f"to the end of the {est.horizon}-step run")
    else:
        print(f"rounded estimate does not settle on {robots} within {est.horizon} steps")
    if rho is None:
        moved = result["final_offset_m"]
        print(f"every robot is back where it started (largest offset {moved:.3g} m)"
              if moved < 1e-9 else f"the robots end up to {moved:.3g} m from their starts")
        return
    print(f"final ratio |v_n'|/|v_n| = {final_ratio:.9g}; spectral radius {rho:.9f} "
          f"({'stable' if rho < 1 else 'UNSTABLE'})")


def print_result(result, summary: dict | None = None, scenario: str | None = None) -> None:
    """The human-readable report of any result (``io.summary.Result``), by the ``kind`` of
    its summary: a run's chains, estimation and formation; a mission's events, estimates and
    recoveries; then a swarm's runtime (transport, rounds per second, messages, faults) or a
    flight's (the body, what was flown)."""
    s = result.summary() if summary is None else summary
    kind = s["kind"]
    if kind == "flight":
        _print_run(result.run, result.run.summary(), scenario)
        _print_flight(s)
    elif kind == "swarm":
        if s.get("mission"):
            _print_mission(result.result, s)
        else:
            _print_run(result.result, s, scenario)
        _print_swarm(s)
    elif kind == "mission":
        _print_mission(result, s)
    else:
        _print_run(result, s, scenario)


def _print_mission(result, summary) -> None:
    """The human-readable report of a mission run."""
    if not summary["stable"]:
        print("warning: unstable parameters (forced); see `polyform stability`", file=sys.stderr)
    print(f"{summary['scenario'] or 'mission'}: {summary['initial_robots']} robots, vertex "
          f"robots {summary['initial_vertices']}; perturbations: "
          f"{result.perturbations.describe()}")
    start = summary["formation_start"]
    if "switch_instant" in summary:  # a swarm: the paper's phases, then a mission
        print(f"estimation phase: {summary['switch_instant']} steps, then the switch "
              "(instants count from the start)")
    else:
        print("first estimates complete at step " + ("-" if start is None else
                                                      f"{start} (t = {start * result.dt:.4g} s)"))
    for ev in summary["events"]:
        extra = f", {ev['heir']} takes over its role" if "heir" in ev else ""
        extra += f", new robot id {ev['id']}" if "id" in ev else ""
        print(f"  event at instant {ev['instant']} (t = {ev['time']:.4g} s): "
              f"{ev['what']}{extra}")
    print(f"{'chain':>10} {'robots':>6} {'estimate':>8} {'started':>8} {'stopped':>8}  trigger")
    for e in summary["estimates"]:
        flag = "  WRONG" if e["estimate"] != e["robots"] else ""
        flag += "  (step cap)" if e["forced"] else ""
        print(f"{e['chain'][0]:>4} ->{e['chain'][1]:>4} {e['robots']:>6} {e['estimate']:>8} "
              f"{e['started']:>8} {e['stopped']:>8}  {e['trigger']}{flag}")
    for r in summary["recovery"]:
        back = ("not back within tolerance" if r["recovered_instant"] is None else
                f"back within tolerance after {r['recovery_time']:.4g} s")
        print(f"  after {r['event']}: {back}")
    conv = summary["converged_instant"]
    print("formation: " + ("not within tolerance at the end" if conv is None else
                            f"within tolerance {summary['tolerance']:g} from step {conv} "
                            f"(t = {conv * result.dt:.4g} s) to the end")
          + f"; final vertex error {summary['final_vertex_error']:.3g} m")
    sf = summary.get("safety")
    if sf:
        print(f"safety filter: radius {sf['radius']:g} m, sensing {sf['sensing']:.3g} m; "
              f"closest pair {sf['closest']:.4g} m; it changed a velocity at "
              f"{sf['acted']} robot-instants, found none safe at {sf['blocked']}"
              + (f"; {sf['held_up']} robots held up at the end (a jam)" if sf.get("held_up")
                 else ""))


def _print_run(result, summary, scenario) -> None:
    """The human-readable report of a plain run."""
    if not summary["stable"]:
        print("warning: unstable parameters (forced); see `polyform stability`", file=sys.stderr)
    est = result.estimation
    print(f"{summary['scenario'] or scenario}: {summary['robots']} robots, "
          f"{len(summary['vertices'])} vertex robots {summary['vertices']}")
    print(f"{'chain':>5} {'from':>5} {'to':>5} {'robots':>6} {'estimate':>8} {'stopped':>8}")
    for i, c in enumerate(summary["chains"]):
        e = "-" if c["estimate"] is None else str(c["estimate"])
        s = "-" if c["stopped_step"] is None else str(c["stopped_step"])
        flag = "" if c["estimate"] in (None, c["robots"]) else "  WRONG"
        print(f"{i:>5} {c['from']:>5} {c['to']:>5} {c['robots']:>6} {e:>8} {s:>8}{flag}")
    if est is not None:
        print(f"estimation: {summary['estimation_steps']} steps "
              f"({result.estimation_time:.4g} s, {est.strategy}"
              + (")" if est.strategy in EVENT_STRATEGIES else f", alpha*dt = {est.delta:g})")
              + ("" if est.complete else "; some vertex robots never stopped"))
    f = result.formation
    conv = summary["formation_converged_step"]
    if conv is None:
        print(f"formation: not within tolerance {f.tolerance:g} after {f.steps} steps "
              f"({f.steps * f.dt:.4g} s)")
    else:
        print(f"formation: within tolerance {f.tolerance:g} from step {conv} "
              f"(t = {conv * f.dt:.4g} s into the formation, {f.law_text()})")
    print(f"final vertex error {summary['final_vertex_error']:.3g} m, "
          f"final max speed {summary['final_max_speed']:.3g} m/s")


def _print_packets(stream) -> None:
    """``fly --dry-run --packets``: every recorded packet, one line each."""
    for r in stream:
        line = f"{r['t']:9.3f} s  drone {r['drone']}  {r['uri']}  {r['kind']}"
        if r["kind"] == "full_state":
            x, y, z = r["pos"]
            vx, vy, vz = r["vel"]
            line += f"  pos ({x:.3f}, {y:.3f}, {z:.3f})  vel ({vx:.3f}, {vy:.3f}, {vz:.3f})"
        print(line)


def _print_flight(s: dict) -> None:
    what = f"{s['body']}" + (" (dry run: no radio)" if s["dry_run"] else "")
    print(f"flight on {what}: {s['drones']} drones at {s['height_m']:g} m, "
          f"{s['flight_time_s']:.1f} s in all (estimation {s['estimation_time_s']:.1f} s, "
          f"formation {s['formation_time_s']:.1f} s), {s['setpoints']} setpoints at "
          f"{s['setpoint_hz']:g} Hz")
    print(f"flown: final vertex error {s['final_vertex_error'] * 100:.2f} cm, "
          f"min separation {s['min_separation_m']:.2f} m, top speed "
          f"{s['max_speed_m_s']:.2f} m/s (commanded {s['max_commanded_speed_m_s']:.2f}), "
          f"tracking error up to {s['max_tracking_error_m'] * 100:.1f} cm horizontally and "
          f"{s['max_height_error_m'] * 100:.1f} cm in height")
    sf = s.get("safety_filter")
    print("safety filter: off" if not sf else
          f"safety filter: radius {sf['radius']:g} m + margin {sf['margin']:g} m, sensing "
          f"{sf['sensing']:.3g} m; it changed a command at {sf['acted']} drone-instants, "
          f"found none safe at {sf['blocked']}")


def _print_swarm(s: dict) -> None:
    t = s["transport"]
    drops = sum(s["messages_dropped"].values())
    if t["middleware"] == "zenoh":
        eps = t["endpoints"]
        eps = ", ".join(eps) if isinstance(eps, list) else eps
        how = f"{s['processes']} processes over Zenoh ({t['mode']}: {eps}; "
    else:
        started = s.get("threads") or s["robots"]  # (robots: those left at the end)
        how = f"{started} robots, {t['robots']}, over {t['middleware']} ("
    print(f"swarm: {how}"
          f"{t['time']}{', HMAC' if t['hmac'] else ''}): {s['rounds_per_s']:.0f} rounds/s, "
          f"{s['messages_sent']} messages sent, {s['messages_received']} received, "
          f"{drops} dropped" + (f" {s['messages_dropped']}" if drops else "")
          + (f", latency {s['latency_mean_ms']:.2f} ms mean" if s["latency_mean_ms"] else ""))
    for ev in s["events"]:
        det = ev.get("detected_after_ms")
        line = f"  {ev['what']} at instant {ev['instant']}"
        if "detected_by" in ev:
            line += f": detected by robots {ev['detected_by']}"
            if det:
                line += f" after {max(det):.1f} ms"
        rec = ev.get("recovered_instant")
        line += ("; formation back within tolerance at instant "
                 f"{rec}" if rec is not None else "; formation not back within tolerance")
        print(line)


def speed_ratio(ratio: float) -> str:
    """A speed ratio that reads at any size: ``12.5x``, ``0.25x``, or ``1/2300`` for one far
    below 1 (three significant digits at most).

    Examples
    --------
    >>> speed_ratio(12.49), speed_ratio(0.25), speed_ratio(1 / 2312.7), speed_ratio(0.0)
    ('12.49x', '0.25x', '1/2,310', '0x')
    """
    if ratio >= 0.1 or ratio <= 0:
        return f"{ratio:.2f}x" if ratio > 0 else "0x"
    inverse = float(f"{1 / ratio:.3g}")
    return f"1/{inverse:,.0f}" if inverse >= 100 else f"1/{inverse:g}"


def bench_table(rows) -> str:
    """Human-readable benchmark table with the ratios measured in the same run."""
    lines = [f"{'phase':<10} {'sigma':>5} {'robots':>9} {'batch':>5} {'backend':<13} "
             f"{'robot-steps/s':>14} {'vs numpy':>9} {'peak mem':>10} {'peak/state':>10}"]
    def key_of(r):
        return (r["phase"], r["sigma"], r["robots"], r["batch"], r.get("law"), r.get("strategy"))

    base = {key_of(r): r["robot_steps_per_s"] for r in rows
            if r["backend"] in ("numpy", "mission-numpy")}
    mission = any(r["backend"].startswith("mission-") for r in rows)
    if mission:
        lines[0] = f"{'what':<32} " + lines[0]
    for r in rows:
        key = key_of(r)
        ratio = (f"{speed_ratio(r['robot_steps_per_s'] / base[key]):>9}" if key in base
                 else f"{'-':>9}")  # no NumPy row to compare with
        what = (f"{r.get('law')} law" if r["phase"] == "formation" else r.get("strategy"))
        lines.append((f"{what:<32} " if mission else "") +
                     f"{r['phase']:<10} {r['sigma']:>5} {r['robots']:>9,} {r['batch']:>5} "
                     f"{r['backend']:<13} {r['robot_steps_per_s']:>14.3g} {ratio} "
                     f"{r['peak_mem_bytes'] / 1e6:>8.1f}MB "
                     f"{r['peak_mem_bytes'] / r['state_bytes']:>10.2f}")
    return "\n".join(lines)
