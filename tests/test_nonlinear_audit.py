"""sparselqg.nonlinear.audit: the sensors no Gaussian design describes, found by the
design's own Monte Carlo. Checked on other rollouts than those the audit chose on: the
range-only robots (ranges to two landmarks and to each other, twice the tests' noise),
whose outlying rollouts are an estimate of the other robot passing on the wrong side,
and a noise at which the same robots' design is consistent (nothing to leave out)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

pytest.importorskip("jax")

import sparselqg as sl  # noqa: E402
from sparselqg.errors import ScenarioWarning  # noqa: E402
from sparselqg.nonlinear import audit_sensors, consistency, design_about_nominal  # noqa: E402
from sparselqg.nonlinear.audit import (  # noqa: E402
    AUDIT_CONFIDENCE,
    AUDIT_ROLLOUTS,
    HONEST_ABOVE,
    HONEST_OUTLYING,
    AuditTrial,
    outlying_bound,
    without,
)
from sparselqg.nonlinear.closed_loop import OUTLYING_PROBABILITY, monte_carlo  # noqa: E402
from sparselqg.nonlinear.estimation import nonlinear_sensors  # noqa: E402
from test_nonlinear_closed_loop import range_only, robots  # noqa: E402


def test_without_leaves_out_one_sensor_of_one_agent():
    sensing = range_only()
    fewer = without(sensing, 1, "other")
    assert fewer.names[0] == sensing.names[0]
    assert fewer.names[1] == ["landmark 0", "landmark 1", "heading+speed"]
    assert fewer.groups[1] == (1, 1, 2)


def test_only_over_confidence_fails_the_check():
    """An agent fails where its outlying share may be above 1 % (the share's 99 % upper
    confidence bound is: of 2,000 rollouts, 10 or more outlying) or its average NEES is
    above the tolerance at more than 10 % of its steps; a conservative design (average
    NEES under 0.8 n: few steps within, none above) passes."""
    def trial(outlying, above, within=(1.0, 1.0)):
        return AuditTrial((), np.array(outlying), np.array(within), np.array(above),
                          np.zeros(2), 1.0, 2000)
    assert trial([0.0, 0.0], [0.0, 0.0], within=(0.3, 0.5)).honest
    assert trial([9 / 2000, 0.0], [HONEST_ABOVE, 0.0]).honest
    assert not trial([0.0, 10 / 2000], [0.0, 0.0]).honest
    assert not trial([0.0, 0.0], [1.5 * HONEST_ABOVE, 0.0]).honest
    # the bound against scipy's binomial: a rate at the bound makes what was seen or less
    # happen with probability 1 - confidence
    from scipy.stats import binom
    bound = outlying_bound([9 / 2000], 2000)[0]
    assert binom.cdf(9, 2000, bound) == pytest.approx(1 - AUDIT_CONFIDENCE, rel=1e-6)
    assert HONEST_OUTLYING > bound > 9 / 2000


def wrong_side(mc, check):
    """Of each agent's outlying rollouts, at the first outlying step, those whose estimate
    of the other robot is at the right distance (within three range noises) but more than
    45° away in bearing: on the wrong side of the circle the range pins."""
    own = (slice(0, 2), slice(4, 6))
    outlying = mc.nees > chi2.ppf(OUTLYING_PROBABILITY, check.dof)
    found = total = 0
    for i in range(2):
        for r in np.flatnonzero(outlying[:, i].any(axis=1)):
            t = np.flatnonzero(outlying[r, i])[0]
            true = mc.x[r, t, own[1 - i]] - mc.x[r, t, own[i]]
            guess = mc.x_hat[r, t, i, own[1 - i]] - mc.x_hat[r, t, i, own[i]]
            turn = np.angle(complex(*true) / complex(*guess), deg=True)
            total += 1
            found += abs(turn) > 45 and abs(np.hypot(*true) - np.hypot(*guess)) < 3 * 0.2
    return found, total


@pytest.fixture(scope="module")
def range_only_audit():
    """The range-only robots at twice the tests' noise, every sensor read (λ = 0): the
    iterated design and :func:`audit_sensors` of it on the default design's rollouts
    (seed 0), shared by the tests of the audit and of the default design."""
    game, nl = robots(2.0)

    def design_at(sensing):
        return design_about_nominal(nl.result, sensing, nl.prior_cov, game=game,
                                    regularization=sl.ConstantRegularization(0.0),
                                    linearization="iterated")
    return game, nl, design_at, audit_sensors(design_at, range_only(), AUDIT_ROLLOUTS, seed=0)


@pytest.mark.slow
def test_the_audit_leaves_out_the_range_between_range_only_robots(range_only_audit):
    """The iterated design leaves 2-4.5 % of an agent's rollouts outlying, most of them
    an estimate on the wrong side of the other robot. Leaving out both robots' range to
    each other, and only that, gives on other rollouts (400: one outlying rollout is
    0.25 %) every step within and at most 1 % outlying, at less than 1 % more cost."""
    _, _, design_at, audit = range_only_audit
    first = audit.trials[0]
    assert first.left_out == () and first.outlying.max() > 0.02 and not first.honest
    assert set(audit.left_out) == {(0, "other"), (1, "other")}, audit
    assert audit.honest
    # every nonlinear sensor of a failing agent was tried, never a linear one
    tried = {pair for t in audit.trials[1:] for pair in t.left_out}
    assert {name for _, name in tried} == {"landmark 0", "landmark 1", "other"}

    original = design_at(range_only())
    mc = monte_carlo(original, 400, seed=7, keep=("x", "x_hat"))
    found, total = wrong_side(mc, consistency(original, mc))
    assert total >= 8 and found >= 0.75 * total, (found, total)

    fresh = consistency(audit.design, monte_carlo(audit.design, 400, seed=7))
    assert fresh.within.min() >= 0.9, fresh.within
    assert fresh.outlying.max() <= HONEST_OUTLYING, fresh.outlying
    assert np.all(audit.chosen.mean_cost < 1.01 * first.mean_cost)


@pytest.mark.slow
def test_the_default_design_is_that_audit(range_only_audit):
    """design_about_nominal without linearization= warns that it left out both robots'
    range to each other and is the audit's design, gains bit for bit; on other rollouts
    (400) the iterated design is over-confident and it is not: every step within
    [0.8 n, 1.25 n], at most 1 % outlying. Its reads line up with the sensors asked
    for, the range never read."""
    game, nl, design_at, audit = range_only_audit
    sensing = range_only()
    with pytest.warns(ScenarioWarning, match=r"the audit left out agent \d's 'other', agent "
                      r"\d's 'other'"):
        audited = design_about_nominal(nl.result, sensing, nl.prior_cov, game=game,
                                       regularization=sl.ConstantRegularization(0.0))
    assert audited.linearization == "audited" and audited.left_out == audit.left_out
    for i in range(2):
        np.testing.assert_array_equal(audited.design.K[i], audit.design.design.K[i])
    assert all("other" not in names for names in audited.sensing.names)
    used = audited.used_on(sensing.names)
    for i in range(2):
        assert used[i].shape == (31, 4) and not used[i][:, 2].any() and used[i][:, [0, 1, 3]].all()
    iterated = design_at(sensing)
    before = consistency(iterated, monte_carlo(iterated, 400, seed=8))
    after = consistency(audited, monte_carlo(audited, 400, seed=8))
    assert before.outlying.max() > 1.5 * HONEST_OUTLYING, before.outlying
    assert after.outlying.max() <= HONEST_OUTLYING, after.outlying
    assert after.within.min() >= 0.9, after.within


@pytest.mark.slow
def test_the_default_design_of_a_consistent_one_leaves_nothing_out(recwarn):
    """Half the tests' noise, every sensor read: the audit plays the design, finds it
    holds, and returns it unchanged but for its name (no warning of a sensor left out);
    its nonlinear sensors are the ranges (the odometry is linear)."""
    game, nl = robots(0.5)
    kwargs = dict(game=game, regularization=sl.ConstantRegularization(0.0))
    audited = design_about_nominal(nl.result, range_only(), nl.prior_cov, **kwargs)
    iterated = design_about_nominal(nl.result, range_only(), nl.prior_cov,
                                    linearization="iterated", **kwargs)
    assert audited.left_out == () and audited.linearization == "audited"
    assert audited.design.overall_usage() == 1.0
    assert not [w for w in recwarn if "left out" in str(w.message)]
    for i in range(2):
        np.testing.assert_array_equal(audited.design.K[i], iterated.design.K[i])
        found = nonlinear_sensors(audited.observations, audited.sensing, i)
        assert [name for name, f in zip(audited.sensing.names[i], found, strict=True) if f] == [
            "landmark 0", "landmark 1", "other"]
