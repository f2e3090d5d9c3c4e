"""The linear pendulum's closed-form responses, compiled (numba): the release fit evaluates them thousands of
times a trial. core.analysis.pendulum.transition_terms is the numpy-facing form."""

from __future__ import annotations

import math

from core.compiled import compiled


@compiled(error_model="numpy")
def transition_terms_into(t, a, c, ec, es):
    """transition_terms of t (N,) into ec, es (N,); where |z| = |delta t^2| < 1e-4 (r -> 0) by their series
    in z."""
    mu = -0.5 * c
    delta = 0.25 * c * c - a
    root = math.sqrt(abs(delta))
    for i in range(t.size):
        ti = t[i]
        z = delta * ti * ti
        if abs(z) < 1e-4:
            e = math.exp(mu * ti)
            ec[i] = e * (1.0 + z / 2.0 + z * z / 24.0)
            es[i] = e * ti * (1.0 + z / 6.0 + z * z / 120.0)
        elif delta > 0:
            fast = math.exp((mu - root) * ti)
            slow = math.exp((mu + root) * ti)
            ec[i] = 0.5 * (slow + fast)
            es[i] = 0.5 * (slow - fast) / root
        else:
            e = math.exp(mu * ti)
            ec[i] = e * math.cos(root * ti)
            es[i] = e * math.sin(root * ti) / root
