import numpy as np
import pytest

from edge.powerline import (
    PowerlineError,
    PowerlineFilter,
    PowerlineParams,
    causal_powerline,
    notch_sos,
    remove_powerline,
)

FS = 2000.0


def _tone_power(x: np.ndarray, f: float, fs: float = FS) -> float:
    t = np.arange(len(x)) / fs
    return float(abs(np.sum(x * np.exp(-2j * np.pi * f * t))) / len(x))


@pytest.fixture(scope="module")
def emg_with_mains() -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    t = np.arange(int(FS * 8)) / FS
    clean = rng.standard_normal((len(t), 3)) * 1e-4
    hum = 5e-4 * np.sin(2 * np.pi * 50 * t)[:, None] + 2e-4 * np.sin(2 * np.pi * 150 * t + 0.3)[:, None]
    return (clean + hum).astype(np.float32), clean


def test_zero_phase_removes_hum_keeps_signal(emg_with_mains):
    x, clean = emg_with_mains
    y = remove_powerline(x, FS)
    assert y.dtype == np.float32 and y.shape == x.shape
    for f in (50.0, 150.0):
        assert _tone_power(y[:, 0], f) < 0.02 * _tone_power(x[:, 0], f)
    # linear filter: what is left of the hum is tiny next to the EMG, and most EMG power is kept
    rms = np.sqrt(np.mean(clean**2))
    err = np.sqrt(np.mean((y[2000:-2000] - remove_powerline(clean, FS)[2000:-2000]) ** 2))
    assert err < 0.02 * rms
    assert np.sqrt(np.mean(y[2000:-2000] ** 2)) > 0.85 * rms  # ~9 % of a white spectrum is notched


def test_causal_removes_hum_after_settling(emg_with_mains):
    x, _ = emg_with_mains
    y = causal_powerline(x, FS)
    for f in (50.0, 150.0):
        assert _tone_power(y[4000:, 1], f) < 0.05 * _tone_power(x[4000:, 1], f)


def test_causal_chunked_equals_whole(emg_with_mains):
    x, _ = emg_with_mains
    f = PowerlineFilter(FS, 3)
    rng = np.random.default_rng(1)
    out, i = [], 0
    while i < len(x):
        n = int(rng.integers(1, 50))
        out.append(f.process(x[i:i + n]))
        i += n
    np.testing.assert_allclose(np.concatenate(out), causal_powerline(x, FS), rtol=0, atol=1e-15)


def test_causal_is_causal(emg_with_mains):
    x, _ = emg_with_mains
    y1 = causal_powerline(x, FS)
    x2 = x.copy()
    x2[5000:] = 0.0
    y2 = causal_powerline(x2, FS)
    np.testing.assert_array_equal(y1[:5000], y2[:5000])


def test_sixty_hz_and_harmonics_below_nyquist():
    sos = notch_sos(1000.0, PowerlineParams(mains_hz=60.0))
    assert len(sos) == 7  # 60..420 Hz < 0.95 * 500
    assert len(notch_sos(FS, PowerlineParams(enabled=False))) == 0
    x = np.ones((10, 2), dtype=np.float32)
    np.testing.assert_array_equal(PowerlineFilter(FS, 2, PowerlineParams(enabled=False)).process(x), x)


def test_bad_input():
    f = PowerlineFilter(FS, 3)
    with pytest.raises(PowerlineError, match="channels"):
        f.process(np.zeros((5, 4)))
    bad = np.zeros((5, 3))
    bad[2, 1] = np.nan
    with pytest.raises(PowerlineError, match="NaN"):
        f.process(bad)
    with pytest.raises(PowerlineError):
        remove_powerline(np.zeros(10), FS)
