"""The gain policy under the control loop's time budget.

Each period the policy maps ``(e, ė)`` to gains. If it takes longer than ``budget_s``,
returns anything non-finite, or no policy is installed, the period flies the documented
constant gains of the scenario instead (``control.translational``) and the reason is
counted. The policy's own result for an over-budget step is discarded, not used late.

With ``enforce_budget=False`` (lockstep, where an inference takes no simulated time) an
overrun is only counted (``over_budget_observed``): how long a call took is the machine's
doing there (a loaded core, a garbage collection, a virtual CPU the host held; seen
2026-12-17 in the suite, where one overrun of the CPU-time budget under load changed a
flight that must be the same on any machine), and it must not change the flight.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from flightapp.control.checks import all_finite
from flightapp.control.fntsmc import SmcGains
from flightapp.control.policy import PolicyGainSource

Array = NDArray[np.float64]
DEFAULT_BUDGET_S = 0.005


def _finite(g: SmcGains) -> bool:
    """Every gain finite (on the twelve floats: eight numpy calls cost more)."""
    return all_finite(g.k1, g.k2, g.k3, g.k4)


class BudgetedGains:
    """A :class:`flightapp.control.loops.GainSource` with a deadline and a fallback."""

    def __init__(
        self,
        policy: PolicyGainSource | None,
        constant: SmcGains,
        budget_s: float = DEFAULT_BUDGET_S,
        clock: Callable[[], float] = time.perf_counter,
        enforce_budget: bool = True,
    ) -> None:
        self.policy = policy
        self.enforce_budget = enforce_budget
        self.constant = constant
        self.budget_s = budget_s
        self.clock = clock
        self.counters: Counter[str] = Counter()
        self.last_fallback: str | None = None
        self.last_elapsed_s = 0.0

    def gains(self, e: Array, e_dot: Array) -> SmcGains:
        if self.policy is None:
            return self._fallback("no_policy")
        handed_over = self._handed_over()
        start = self.clock()
        g = self.policy.gains(e, e_dot)
        self.last_elapsed_s = self.clock() - start
        if self.last_elapsed_s > self.budget_s:
            if self.enforce_budget:
                return self._fallback("over_budget")
            self.counters["over_budget_observed"] += 1
        # A NaN observation or a non-finite output: the network's own rule already gave this
        # row its file's fallback gains (gain_contract.gains_from_action); this step flies
        # the scenario's constants and counts it, like any other non-finite result.
        if self._handed_over() != handed_over or not _finite(g):
            return self._fallback("non_finite")
        self.last_fallback = None
        self.counters["policy"] += 1
        return g

    def _handed_over(self) -> int:
        """Rows the policy network has answered with its fallback so far (0 without one)."""
        network = getattr(self.policy, "policy", None)
        counters = getattr(network, "counters", None)
        if counters is None:
            return 0
        return int(counters.nan_inputs + counters.nonfinite_outputs)

    def _fallback(self, reason: str) -> SmcGains:
        self.counters[reason] += 1
        self.last_fallback = reason
        return self.constant
