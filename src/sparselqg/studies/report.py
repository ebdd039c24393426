"""``report.md``: each claim of the paper's Section IV-B with our numbers.

Each claim is tested by a plain, stated criterion and reported as supported or
not, with the numbers; a faithful negative is worth more than a tuned positive.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Protocol

import numpy as np
from numpy.typing import NDArray

from ..scenarios.base import Scenario
from .metrics import overall_sensor_usage

if TYPE_CHECKING:
    from ..design import EstimatorDesign
    from ..regularization import Regularization
    from ..simulate import Rollouts


class Case(Protocol):
    """What the report reads of a case (:class:`~sparselqg.studies.experiment.CaseResult`,
    not imported: that module imports this one)."""

    @property
    def label(self) -> str: ...

    @property
    def regularization(self) -> Regularization: ...

    @property
    def design(self) -> EstimatorDesign: ...

    @property
    def rollouts(self) -> Rollouts: ...

    @property
    def expected_cost(self) -> NDArray[np.float64]: ...

__all__ = ["paper_report", "tracking_errors"]

#: "Frequently measure": a sensor used in at least this fraction of the control steps.
FREQUENT = 0.25
#: "Track the reference well": the mean path's root-mean-square error in each axis at
#: most this fraction of the reference's own root-mean-square (its distance from 0).
TRACKS_WELL = 0.1
AXES = ("x", "y")


def tracking_errors(x: np.ndarray, reference: np.ndarray) -> dict:
    """How closely the leader's positions follow its reference, per axis.

    Parameters
    ----------
    x : (R, T+1, 2) ndarray
        The leader's position in each rollout.
    reference : (T+1, 2) ndarray

    Returns
    -------
    dict of (2,) ndarray
        ``"mean_path"``: the root-mean-square over t of the mean path's error;
        ``"rollouts"``: over t and the rollouts of each rollout's error;
        ``"amplitude"``: the least-squares factor a with mean path ≈ a · reference
        (1 follows the reference, 0 ignores it); ``"reference"``: the reference's
        own root-mean-square.
    """
    mean_path = x.mean(axis=0)
    return {"mean_path": np.sqrt(np.mean((mean_path - reference) ** 2, axis=0)),
            "rollouts": np.sqrt(np.mean((x - reference) ** 2, axis=(0, 1))),
            "amplitude": np.sum(mean_path * reference, axis=0) / np.sum(reference**2, axis=0),
            "reference": np.sqrt(np.mean(reference**2, axis=0))}


def _tracking_claim(scenario: Scenario, results: Mapping[str, Case]) -> list[str]:
    """The paper's "allows R1 to track the reference path well", in numbers (R1 is the
    leader, robot 0, positions x[..., 0:2]); nothing where no rollout kept its path."""
    if scenario.reference is None or any(r.rollouts.x is None for r in results.values()):
        return []
    errors = {k: tracking_errors(x[..., 0:2], scenario.reference)
              for k, r in results.items() if (x := r.rollouts.x) is not None}
    lines = ["## Tracking: \"allows R1 to track the reference path well\"", "",
             "R1's (the leader's) position against its reference path over t = 0..T: the "
             "root-mean-square error of the mean path (over the rollouts) and of the "
             "rollouts themselves, and the amplitude a of the least-squares fit mean path "
             "≈ a · reference (1: follows it, 0: ignores it), per axis. The reference's own "
             "root-mean-square is " + " and ".join(
                 f"{ref:.2f} in {axis}" for axis, ref in
                 zip(AXES, next(iter(errors.values()))["reference"], strict=True)) + ".", "",
             "| case | RMS error x (mean path) | RMS error x (rollouts) | amplitude x "
             "| RMS error y (mean path) | RMS error y (rollouts) | amplitude y |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for k, e in errors.items():
        lines.append(f"| {results[k].label} | " + " | ".join(
            f"{e['mean_path'][a]:.2f} | {e['rollouts'][a]:.2f} | {e['amplitude'][a]:.2f}"
            for a in range(2)) + " |")
    case = "adaptive" if "adaptive" in errors else next(iter(errors))
    e = errors[case]
    relative = e["mean_path"] / e["reference"]
    ok = bool(np.all(relative <= TRACKS_WELL))
    words = [f"in {axis} {_follows(e['amplitude'][a], relative[a])} (RMS error "
             f"{e['mean_path'][a]:.2f}, {relative[a]:.0%} of the reference's)"
             for a, axis in enumerate(AXES)]
    spread = max(abs(errors[k]["mean_path"] - e["mean_path"]).max() for k in errors)
    lines += ["", f"With the {results[case].label} case, R1's mean path "
              + "; ".join(words) + f". Criterion: the mean path's RMS error at most "
              f"{TRACKS_WELL:.0%} of the reference's in both axes. {_verdict(ok)}.", "",
              f"The cases' mean-path errors differ by at most {spread:.2f}: the game's "
              "weights (R1's control weight against its tracking weight), not the "
              "estimator, set how closely R1 follows; the design that uses every sensor "
              "(λ = 0) tracks no better.", ""]
    return lines


def _follows(amplitude: float, relative: float) -> str:
    """The mean path against the reference along one axis, in words."""
    if relative <= TRACKS_WELL:
        return "follows the reference"
    if abs(amplitude) < 0.1:
        return "does not follow the reference at all"
    return f"follows the reference at about {amplitude:.0%} of its amplitude"


def _verdict(ok: bool | None) -> str:
    """A claim's verdict; None: the run cannot test it (e.g. a horizon too short)."""
    if ok is None:
        return "**not testable** in this run"
    return "**supported**" if ok else "**not supported**"


def _combined(verdicts: list) -> bool | None:
    """One verdict from several: refuted by any, else untestable if any part is."""
    if False in verdicts:
        return False
    return None if None in verdicts or not verdicts else True


def _mean_change(changes: np.ndarray, what: str) -> str:
    """``changes.size`` agent-steps and their mean, in words when there is none."""
    if changes.size == 0:
        return f"no agent-step {what}"
    plural = "s" if changes.size != 1 else ""
    return (f"{changes.size} agent-step{plural} {what}, mean change of tr Σ_post "
            f"{changes.mean():+.3f}")


def _monte_carlo(mean: float, standard_error: float) -> str:
    """A Monte Carlo mean ± its standard error (undefined for a single rollout)."""
    if not np.isfinite(standard_error):
        return f"{mean:.2f} (one rollout: no standard error)"
    return f"{mean:.2f} ± {standard_error:.2f}"


def _usage_table(results: Mapping[str, Case], names: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| case | agent | " + " | ".join(f"uses {s}" for s in names[0]) + " | overall |",
             "|---|---|" + "---|" * len(names[0]) + "---|"]
    for r in results.values():
        for i, u in enumerate(r.design.sensor_usage()):
            lines.append(f"| {r.label} | R{i + 1} | " + " | ".join(f"{x:.3f}" for x in u)
                         + f" | {u.mean():.3f} |")
    return lines


def _skip_and_drop(design: EstimatorDesign) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Mean change of agents' trace Σ_post after a step with no sensor and with all."""
    rises, drops = [], []
    for i, used in enumerate(design.used):
        tr = design.trace_post[i]
        for t in range(1, design.horizon):
            step = tr[t] - tr[t - 1]
            if not used[t].any():
                rises.append(step)
            elif used[t].all():
                drops.append(step)
    return (np.array(rises), np.array(drops))


def _covariance_claim(design: EstimatorDesign) -> tuple[str, bool | None]:
    """Claim (iii) for one design: its numbers in words, and whether they support it
    (None when the horizon has no first half to compare the second with, T = 1)."""
    rises, drops = _skip_and_drop(design)
    control_steps = design.trace_post[:, :-1]            # t = 0..T-1, T >= 1
    half = design.horizon // 2
    peak = float(control_steps.max())
    rise_ok = rises.size == 0 or rises.mean() > 0
    drop_ok = drops.size == 0 or drops.mean() < 0
    line = (f"{_mean_change(rises, 'with no sensor')}; "
            f"{_mean_change(drops, 'with all sensors')}; peak tr Σ_post {peak:.3f}")
    if half == 0:
        return (line + " (one control step: no halves to compare)",
                False if not (rise_ok and drop_ok) else None)
    late = float(control_steps[:, half:].max())
    bounded = late <= 1.5 * float(control_steps[:, :half].max()) + 1e-12
    return line + f" (second half {late:.3f})", rise_ok and drop_ok and bounded


def paper_report(scenario: Scenario, results: Mapping[str, Case], summary: dict) -> str:
    """The markdown report of ``sparselqg reproduce``."""
    const = [k for k in ("lambda_0", "lambda_50", "lambda_1000") if k in results]
    usage = {k: overall_sensor_usage(results[k].design) for k in results}
    total_exp = {k: float(np.sum(results[k].expected_cost)) for k in results}
    out = _report_heading(scenario, summary)
    out += _usage_and_costs(scenario, results, total_exp)
    out += _usage_claim(results, const, usage)
    out += _cost_claim(results, const, total_exp)
    out += _covariance_section(results, const)
    if "adaptive" in results:
        out += _adaptive_section(results, const, usage, total_exp)
    out += _tracking_claim(scenario, results)
    return "\n".join(out)


def _report_heading(scenario: Scenario, summary: dict) -> list[str]:
    """The title, the run's parameters, and a note on the printed displacements."""
    p = summary["parameters"]
    out = ["# Reproduction of Section IV-B", "",
           f"sparselqg {summary['version']}, formation game ({scenario.name}), "
           f"T = {p['horizon']}, r_th = {p['r_th']}, solver {p['solver']}, "
           f"{p['rollouts']} rollout{'s' if p['rollouts'] != 1 else ''}, seed {p['seed']}. "
           "Costs are the J^i as printed (docs/conventions.md, 17); 'expected' is exact "
           "(no sampling), 'MC' the Monte Carlo mean ± its standard error.", ""]
    if scenario.warnings:
        out += ["Note: the printed displacements are inconsistent (docs/conventions.md, 4): "
                + "; ".join(scenario.warnings) + ". The paper's values are used as printed.",
                ""]
    return out


def _usage_and_costs(scenario: Scenario, results: Mapping[str, Case],
                     total_exp: dict[str, float]) -> list[str]:
    """The sensor-usage table and every player's expected and Monte Carlo cost."""
    out = ["## Sensor usage (fraction of the T control steps)", "",
           *_usage_table(results, scenario.observations.names), "",
           "## Costs", "",
           "| case | player | expected | MC mean ± s.e. |", "|---|---|---|---|"]
    for k, r in results.items():
        se = r.rollouts.sem_cost
        for i in range(len(r.expected_cost)):
            out.append(f"| {r.label} | R{i + 1} | {r.expected_cost[i]:.2f} | "
                       f"{_monte_carlo(r.rollouts.mean_cost[i], se[i])} |")
        out.append(f"| {r.label} | total | {total_exp[k]:.2f} | |")
    out.append("")
    return out


def _usage_claim(results: Mapping[str, Case], const: list[str], usage: dict[str, float]
                 ) -> list[str]:
    """Claim (i): sensor usage decreases as λ increases."""
    u = [usage[k] for k in const]
    ok1 = all(a >= b for a, b in zip(u, u[1:], strict=False)) and u[0] > u[-1]
    return ["## Claim (i): sensor usage decreases as the regularisation level increases", "",
            "Overall usage: " + ", ".join(f"{results[k].label}: {usage[k]:.3f}" for k in const)
            + f". Criterion: non-increasing in λ and lower at the largest λ. {_verdict(ok1)}.",
            ""]


def _cost_claim(results: Mapping[str, Case], const: list[str], total_exp: dict[str, float]
                ) -> list[str]:
    """Claim (ii): stronger regularisation degrades control performance."""
    e = [total_exp[k] for k in const]
    ok2 = all(a <= b for a, b in zip(e, e[1:], strict=False)) and e[0] < e[-1]
    return ["## Claim (ii): stronger regularisation reduces sensing but degrades control "
            "performance", "",
            "Total expected cost (sum over robots): "
            + ", ".join(f"{results[k].label}: {total_exp[k]:.2f}" for k in const)
            + f". Criterion: non-decreasing in λ, higher at the largest λ. {_verdict(ok2)}.", ""]


def _covariance_section(results: Mapping[str, Case], const: list[str]) -> list[str]:
    """Claim (iii): the covariance rises when skipped, drops when dense, stays bounded
    (each regularised constant case: :func:`_covariance_claim`)."""
    lines, verdicts = [], []
    for k in const[1:]:
        line, ok = _covariance_claim(results[k].design)
        lines.append(f"- {results[k].label}: {line}")
        verdicts.append(ok)
    ok3 = _combined(verdicts)
    return ["## Claim (iii): the error grows when measurements are skipped, drops sharply "
            "when dense measurements are taken, and stays bounded", "", *lines, "",
            "Criterion: a positive mean change after skipped steps, a negative one after "
            "dense steps, and no growth of the peak from the first to the second half of the "
            f"horizon (within 50 %; it takes T ≥ 2). {_verdict(ok3)}.", ""]


def _adaptive_section(results: Mapping[str, Case], const: list[str],
                      usage: dict[str, float], total_exp: dict[str, float]) -> list[str]:
    """The control-adaptive case's four claims, and why its λ makes them hold."""
    a = results["adaptive"].design.sensor_usage()
    r1_self = a[0][0] >= max(a[0][1:])
    followers_all = all(a[i].min() >= FREQUENT for i in (1, 2))
    leader_first = all(a[i][0] > a[i][3 - i] for i in (1, 2))
    dominated_by = [results[k].label for k in const
                    if usage[k] <= usage["adaptive"] and total_exp[k] <= total_exp["adaptive"]
                    and (usage[k], total_exp[k]) != (usage["adaptive"], total_exp["adaptive"])]
    lam0 = [results["adaptive"].design.lam[i][1] for i in range(3)]
    why = (f"Why: at the start of the horizon R1's λ on R2 and R3 is {lam0[0][1]:.0f} "
           f"(L2: its Nash gain on them is zero), below its λ on itself, "
           f"{lam0[0][0]:.0f} (L1/‖Γ¹[1]‖); R2's λ on R1, R2, R3 is "
           f"{', '.join(f'{x:.0f}' for x in lam0[1])}, so the followers are pushed to "
           "measure themselves. Near the end the Nash gains vanish and every λ grows "
           "without bound.")
    return ["## Control-adaptive regularisation", "",
            f"- R1 prioritises self-measurement: R1 uses R1 {a[0][0]:.3f}, R2 {a[0][1]:.3f},"
            f" R3 {a[0][2]:.3f}. {_verdict(r1_self)}.",
            f"- R2 and R3 still frequently measure all robots: R2 "
            f"{np.round(a[1], 3).tolist()}, R3 {np.round(a[2], 3).tolist()}. "
            f"{_verdict(followers_all)} (criterion: every sensor of R2 and R3 used in at "
            f"least {FREQUENT:.0%} of the steps).",
            f"- R2 and R3 measure R1 more often than each other: R2 uses R1 {a[1][0]:.3f} vs "
            f"R3 {a[1][2]:.3f}; R3 uses R1 {a[2][0]:.3f} vs R2 {a[2][1]:.3f}. "
            f"{_verdict(leader_first)}.",
            f"- A better balance than static regularisation: adaptive uses "
            f"{usage['adaptive']:.3f} of the sensing at a total expected cost of "
            f"{total_exp['adaptive']:.2f}. "
            + (f"It is dominated (less or equal sensing and cost) by: {', '.join(dominated_by)}"
               f". {_verdict(False)}." if dominated_by else
               f"No constant case has both less sensing and a lower cost. {_verdict(True)} "
               "(criterion: adaptive lies on the Pareto front of the four cases)."),
            "", why, ""]
