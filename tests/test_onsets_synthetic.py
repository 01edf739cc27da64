"""Synthetic rest against real rest: every onset rule's false-onset rate on the generator's rest is within 2x of
its rate on real rest (issue 29; the real figures: docs/onsets.md, measured with ``gazegrasp onsets``)."""

import numpy as np
import pytest

from edge.onset_eval import onset_times
from edge.onset_params import RULES
from edge.onset_rules import fit_reference
from edge.onsets import OnsetParams, onsets_offline
from edge.powerline import causal_powerline
from sim_sources.synthetic import generate_rest
from sim_sources.synthetic_plan import Physiology

FS = 2000.0
#: false onsets per minute of REAL rest (rest files of the test splits, calibration on another split), per rule:
#: ContractionIntensity (1 kHz), CIIL ElectrodeShift (200 Hz), long-term 30-day set (200 Hz). docs/onsets.md.
REAL_REST_PER_MIN = {
    "rest": (0.88, 1.18, 1.06),
    "gated": (1.65, 14.2, 6.8),
    "paper": (121.0, 120.0, 98.6),
    "hodges": (44.5, 21.6, 8.1),
    "tkeo": (65.3, 33.4, 20.3),
}


@pytest.fixture(scope="module")
def synthetic_rest_rates():
    """Rates on 4 synthetic subjects x 80 s of rest: 20 s calibration rest, then 3 s files (like the real sets)."""
    counts = {r: [0, 0.0] for r in RULES}
    for seed in range(4):
        x = causal_powerline(generate_rest(80.0, seed, FS).astype(np.float64), FS)
        cal, test = x[:int(20 * FS)], x[int(20 * FS):]
        n = int(3 * FS)
        for rule in RULES:
            p = OnsetParams(rule=rule)
            ref = fit_reference([cal[i:i + n] for i in range(0, len(cal), n)], FS, p) if p.referenced else None
            for i in range(0, len(test) - n + 1, n):
                e, tr = onsets_offline(test[i:i + n], FS, p, reference=ref)
                counts[rule][0] += len(onset_times(e, tr.active, FS))
                counts[rule][1] += np.isfinite(tr.threshold if p.referenced else tr.bollinger).sum() * p.step_s
    return {r: c / (s / 60.0) for r, (c, s) in counts.items()}


@pytest.mark.parametrize("rule", RULES)
def test_false_onset_rate_on_synthetic_rest_is_within_2x_of_real(synthetic_rest_rates, rule):
    """Against CIIL (the generator's rest was fitted to it: all five rules; the three sets differ by up to 9x
    for one rule, so no single rest matches all three: docs/onsets.md gives the synthetic / real ratios)."""
    real = REAL_REST_PER_MIN[rule][1]
    synth = synthetic_rest_rates[rule]
    assert real / 2 <= synth <= real * 2, (rule, synth, real, synthetic_rest_rates)


def test_rest_generator_is_seeded_and_parameterised():
    a = generate_rest(3.0, 7, FS, 4)
    np.testing.assert_array_equal(a, generate_rest(3.0, 7, FS, 4))
    assert a.shape == (6000, 4) and a.dtype == np.float32
    assert not np.array_equal(a, generate_rest(3.0, 8, FS, 4))
    quiet = Physiology(rest_wander_sd=0.0, rest_flicker_sd=0.0, rest_burst_per_min=0.0, rest_artefact_per_min=0.0)
    q = causal_powerline(generate_rest(20.0, 1, FS, physiology=quiet).astype(np.float64), FS)
    r = causal_powerline(generate_rest(20.0, 1, FS).astype(np.float64), FS)
    n = int(0.1 * FS)

    def cv(x):  # within-file variability of the 100 ms AvgRmsEmg
        k = len(x) // n
        e = np.sqrt((x[:k * n] ** 2).reshape(k, n, -1).mean(axis=1)).mean(axis=1)
        return e.std() / e.mean()

    assert cv(r) > 1.5 * cv(q)  # the rest activity is what makes the rest realistic; off gives the old rest
