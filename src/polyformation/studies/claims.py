"""The paper's claims checked against the reproduction's runs (``polyform reproduce``): each
``Claim`` with what was measured and the verdict, and the direct computations behind the
errata (``_errata_facts``). ``studies.reproduce`` runs the experiments and re-exports
``Claim``.

Examples
--------
>>> Claim("x", "Eq. 1", "1 + 1 = 2", "2", 2, "agree", "").verdict
'agree'
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..model.estimators import estimate_count, steady_ratio
from ..model.stability import (
    estimation_matrix,
    estimation_spectral_radius,
    formation_matrix,
    formation_spectral_radius,
    max_stable_delta,
    paper_bound,
    path_modes,
)

__all__ = ["Claim"]


@dataclass
class Claim:
    """One claim of the paper, what we measured, and the verdict."""

    id: str
    source: str
    claim: str
    measured: str
    value: object
    verdict: str  # agree | differ | partly
    why: str



def _errata_facts() -> dict:
    """Direct computations behind the errata."""
    nprime, alpha, dt = 6, 0.5, 0.01
    beta = alpha * dt / 2
    A = estimation_matrix(nprime, alpha, dt, 2)
    block = np.linalg.inv(np.linalg.inv(np.eye(A.shape[0]) + A)[-nprime:, -nprime:])
    n, a, d = 5, 0.5, 0.05
    A1 = estimation_matrix(n, a, d, 1)
    Ad = formation_matrix(n, a, d, 1) - A1
    k = 10
    lhs = np.linalg.matrix_power(A1 + Ad, k)
    rhs = np.linalg.matrix_power(A1, k) + k * np.linalg.matrix_power(A1, k - 1) @ Ad
    return {
        "schur_diag": float(np.diag(block).mean()), "schur_off": float(np.diag(block, 1).mean()),
        "beta": beta,
        "commutator_norm": float(np.linalg.norm(A1 @ Ad - Ad @ A1)),
        "power_rel_error": float(np.linalg.norm(lhs - rhs) / np.linalg.norm(lhs)),
        "printed_20": float(estimate_count(steady_ratio(20, 0.005, "two-instant"), 0.005,
                                           "two-instant-as-printed")),
        "thm1_bound_20": paper_bound(19, 1), "thm3_bound_20": paper_bound(19, 2),
        "exact2_20": max_stable_delta(path_modes(19), 2),
        "sigma2_est_first_unstable": next(m for m in range(2, 200)
                                          if estimation_spectral_radius(m - 1, 0.005, 2) >= 1),
        "af2_at_thm1_bound_20": formation_spectral_radius(20, paper_bound(20, 1), 2),
    }


def _fmt(x, nd=3):
    if x is None:
        return "none"
    if isinstance(x, float):
        return f"{x:.{nd}g}"
    return str(x)


def _claims(f: dict) -> list:
    e = f.setdefault("errata", _errata_facts())
    out = []

    def add(cid, source, claim, measured, value, ok, why, partly=False):
        verdict = "agree" if ok else ("partly" if partly else "differ")
        out.append(Claim(cid, source, claim, measured, value, verdict, why))

    _claims_estimation(f, e, add)
    _claims_hexagon(f, e, add)
    _claims_experiment(f, e, add)
    add("thm5-proof", "Proof of Theorem 5", "(A + A_d)^k = A^k + k A^(k-1) A_d.",
        f"||A A_d - A_d A|| = {e['commutator_norm']:.3g}; relative error of the identity at "
        f"k = 10: {e['power_rel_error']:.3g}", e["power_rel_error"], False,
        "A and A_d do not commute; the per-mode spectra replace the argument")
    return out


def _claims_estimation(f: dict, e: dict, add) -> None:
    """The claims of the estimation part of Section V."""
    if "fig3" in f:
        d = f["fig3"]
        lat, two, pr = d["latest"], d["two-instant"], d["two-instant-as-printed"]
        add("fig3-latest", "Thm 2, Fig. 3", "Estimator (3.36) gives the precise count in finite "
            "time (20-robot chain, dt = 0.01, alpha = 0.5).",
            f"estimate {lat['estimate']}; rounded estimate right from {_fmt(lat['settled_s'])} s; "
            f"online rule stopped at {_fmt(lat['stopped_s'])} s", lat, lat["estimate"] == 20,
            "exact once the transient has decayed; the stop rule adds a safety window")
        add("fig3-two-instant", "Thm 4, Fig. 3", "Estimator (3.55) gives the precise count in "
            "finite time.",
            f"as printed: {pr['final_value']:.4f} (rounds to {round(pr['final_value'])}, rule "
            f"never stops); corrected: estimate {two['estimate']}, stopped at "
            f"{_fmt(two['stopped_s'])} s", {"printed": pr, "corrected": two}, False,
            "the printed (1 - beta) is a misprint for (1 + beta); the corrected formula is exact",
            partly=two["estimate"] == 20)
    if "fig4" in f:
        d = f["fig4"]
        sizes = d["sizes"]
        lat, two = d["mean_settle_few"]["latest"], d["mean_settle_few"]["two-instant"]
        r_small = two[0] / lat[0]
        add("fig4-small", "Sec. V-A, Fig. 4", "For small groups both strategies converge almost "
            "equally fast.", f"n = {sizes[0]}: {lat[0]:.2f} s (latest) vs {two[0]:.2f} s "
            f"(two-instant), mean of {d['paper_runs']} runs", {"latest": lat[0],
                                                               "two-instant": two[0]},
            0.67 < r_small < 1.5, f"ratio {r_small:.2f}")
        add("fig4-large", "Sec. V-A, Fig. 4", "For larger groups (3.36) gives the precise "
            "estimate in less time than (3.55).", f"n = {sizes[-1]}: {lat[-1]:.1f} s (latest) vs "
            f"{two[-1]:.1f} s (two-instant); medians over {d['runs']} runs: "
            f"{d['median_settle']['latest'][-1]:.1f} s vs {d['median_settle']['two-instant'][-1]:.1f} s",
            {"latest": lat[-1], "two-instant": two[-1]}, lat[-1] < two[-1],
            "sigma = 2 nears its stability limit (n = 31 at alpha dt = 0.005), so it slows down")
        wrong = sum(d["wrong"].values())
        add("remark2", "Remark 2", "Rounding once the estimate settles gives the count in finite "
            "time.", f"online stopping rule: {wrong} wrong of {2 * d['total']} runs (sizes "
            f"{sizes[0]}..{sizes[-1]}, both strategies)", d["wrong"], wrong == 0,
            "the rule waits three slowest time constants of the guessed chain within 0.25 of "
            "an integer")
    if "fig5" in f:
        d = f["fig5"]
        lat, two = d["latest"]["change_at_20"], d["two-instant"]["change_at_20"]
        add("fig5", "Sec. V-A, Fig. 5", "Strategy (16) is more sensitive to the group size.",
            f"relative change of the ratio per added robot at n = 20: {two:.2e} (two-instant) "
            f"vs {lat:.2e} (latest); at n = 40: {d['two-instant']['change_at_40']:.2e} vs "
            f"{d['latest']['change_at_40']:.2e}", {"latest": lat, "two-instant": two}, two > lat,
            "two-instant's sensitivity falls like 1/n^2, latest's geometrically")
        c = d["formula_seconds_per_1e6"]
        add("complexity", "Sec. V-A", "The more concise (3.55) has lower computation "
            "complexity.", f"{c['two-instant'] * 1e3:.1f} ms vs {c['latest'] * 1e3:.1f} ms per "
            "1e6 evaluations (median of 5)", c, c["two-instant"] < c["latest"],
            "one division against logarithms")


def _claims_hexagon(f: dict, e: dict, add) -> None:
    """The claims of the hexagon part of Section V."""
    if "hexagon" in f:
        d = f["hexagon"]
        e150 = d["error_at"][150]
        add("fig6", "Sec. V-B, Fig. 6", "The 120-robot hexagon is formed by about t = 150 s "
            "(dt = 0.05, alpha = 0.5).", f"max vertex error at 150 s: {e150:.3g} m (peak "
            f"{d['peak_error']:.3g} m at {d['peak_at_s']:.0f} s); below 1e-3 m from "
            f"{_fmt(d['converged_s'], 4)} s", d["error_at"], e150 < 0.1,
            "the chains form a cascade that amplifies errors before they decay; the slowest "
            "mode of a 20-robot chain has radius >= sqrt(cos(pi/40)) = 0.99846 per step")
        add("fig7", "Sec. V-B, Fig. 7", "The relative distance errors converge to zero.",
            f"final max error {d['final_error']:.2g} m", d["final_error"], d["final_error"] < 1e-6,
            "sigma = 1 is Schur-stable")
        add("fig8", "Sec. V-B, Fig. 8", "At equilibrium the robots are static.",
            f"final max speed {d['final_max_speed']:.2g} m/s", d["final_max_speed"],
            d["final_max_speed"] < 1e-6, "")
        add("sigma2-hexagon", "Sec. IV, (22)", "The formation law works with sigma_k in {1, 2} "
            "(sigma of the hexagon not stated).", f"sigma = 2: spectral radius "
            f"{d['sigma2_radius']:.5f} > 1 (stable only for alpha dt < "
            f"{d['sigma2_limit']:.5f}); forced run error {d['sigma2_error_end']:.3g} m after "
            f"{d['sigma2_seconds']:.0f} s", d["sigma2_radius"], False,
            "only sigma = 1 can be what the paper ran", partly=True)
        full = d["full_run"]
        ok = all(c["estimate"] == c["robots"] for c in full["chains"])
        add("pipeline", "Sec. III + IV", "The two processes can be implemented successively.",
            f"built-in hexagon-120 with estimation: counts {[c['estimate'] for c in full['chains']]}"
            f" after {full['estimation_steps']} steps; formed (1e-3) at "
            f"{_fmt(full['formation_converged_time'], 4)} s", full["chains"], ok,
            "estimation on all chains at once, then the formation from where it left the robots")


def _claims_experiment(f: dict, e: dict, add) -> None:
    """The claims of the experiment part of Section V."""
    if "experiment" in f:
        d = f["experiment"]
        ok = all(v == d["runs"] for v in d["correct"].values())
        add("exp-estimation", "Sec. V-C", "Both algorithms estimate the chains 2, 3, 2 "
            "precisely (dt = 1, alpha = 0.1).", f"correct in {d['correct']['latest']}/{d['runs']} "
            f"(latest) and {d['correct']['two-instant']}/{d['runs']} (two-instant) runs; latest "
            f"stop {d['max_stop_s']['latest']:.0f} s at most", d["correct"], ok, "")
        add("exp-formation", "Sec. V-C", "The robots settle on the triangle with the in-between "
            "robots evenly distributed (dt = 0.2, alpha = 0.3).", f"final error "
            f"{d['final_error'][1]:.2g} m, largest deviation from even spacing "
            f"{d['spacing_deviation']:.2g} m; formed at {_fmt(d['converged_s'][1])} s (sigma 1), "
            f"{_fmt(d['converged_s'][2])} s (sigma 2)", d["final_error"],
            d["final_error"][1] < 1e-6 and d["spacing_deviation"] < 1e-6, "")
    if "stability" in f:
        d = f["stability"]
        for kind, sigma, thm in (("estimation", 1, "Theorem 1"), ("estimation", 2, "Theorem 3")):
            c = d[f"{kind}-{sigma}"]
            ratio = (1.0 if sigma == 1 else e["exact2_20"]) / (e["thm1_bound_20"] if sigma == 1
                                                             else e["thm3_bound_20"])
            add(f"thm{1 if sigma == 1 else 3}", thm, f"The spectral radius of "
                f"{'A' if sigma == 1 else 'A_r'} is below 1 under the stated bound on alpha dt.",
                f"{c['bound_points_unstable']} unstable of {c['bound_points']} grid points below "
                f"the bound; exact limit / bound at n = 20: {ratio:.1f}",
                c, c["bound_points_unstable"] == 0,
                "sufficient, but conservative" + ("" if sigma == 1 else
                f"; the paper's alpha dt = 0.005 breaks it from n = 20 yet is stable up to "
                f"n = {e['sigma2_est_first_unstable'] - 1}"))
        f2 = d["formation-2"]
        add("thm5-sigma2", "Theorem 5", "The formation is stable under Theorem 1's condition; "
            "the sigma = 2 proof is similar.", f"A_f with sigma = 2, 20 robots, at Theorem 1's "
            f"alpha dt = {paper_bound(20, 1):.4f}: spectral radius {e['af2_at_thm1_bound_20']:.5f}"
            f"; even Theorem 3's form leaves {f2['bound_points_unstable']} of "
            f"{f2['bound_points']} grid points below it unstable",
            e["af2_at_thm1_bound_20"], False, "true for sigma = 1 (stable for all alpha dt < 1), "
            "false for sigma = 2", partly=True)
