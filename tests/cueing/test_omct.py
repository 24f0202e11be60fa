"""The OMCT (Hosman & Advani 2016): its frequencies, and the measurement against a known transfer function."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from services.cueing import classical
from services.cueing.base import MotionLimits, condition
from services.cueing.cli import main
from services.cueing.omct import OMCT_FREQUENCIES_RADPS, fit_sine, omct


def test_the_twelve_frequencies_are_hosman_and_advanis() -> None:
    # 10^(k/5) rad/s, k = −5 … 6: 0.1, 0.158, 0.251, 0.398, 0.631, 1, 1.585, 2.512, 3.981, 6.310, 10, 15.85
    assert len(OMCT_FREQUENCIES_RADPS) == 12
    assert OMCT_FREQUENCIES_RADPS[0] == pytest.approx(0.1) and OMCT_FREQUENCIES_RADPS[-1] == pytest.approx(15.849, 1e-4)
    assert np.allclose(np.diff(np.log10(OMCT_FREQUENCIES_RADPS)), 0.2)


def test_the_sine_fit_recovers_amplitude_and_phase() -> None:
    t = np.arange(0, 20, 0.01)
    a, ph = fit_sine(0.7 * np.sin(1.3 * t - 0.4) + 0.05 * np.sin(7.0 * t), t, 1.3)
    assert a == pytest.approx(0.7, rel=2e-3) and ph == pytest.approx(-0.4, abs=2e-3)


def test_classical_measured_by_sines_is_its_transfer_function_and_stays_linear() -> None:
    """The classical washout's platform acceleration / input is K s³/((s² + 2ζωn s + ωn²)(s + ωb)) (its accel_tf);
    through the real algorithm, limits and Tustin discretisation included, the OMCT measures it within 0.3 % in
    gain and 0.1° in phase at every frequency."""
    lim = MotionLimits()
    pts = omct("classical", lim)
    p = classical.params_for(lim, 0.01, False)
    num, den = classical.accel_tf(p)
    _, h = signal.freqs(num, den, [q.omega_radps for q in pts])
    for q, hh in zip(pts, h, strict=True):
        assert q.limited == 0
        assert q.gain == pytest.approx(abs(hh), rel=3e-3)
        assert q.phase_deg == pytest.approx(math.degrees(np.angle(hh)), abs=0.1)


def test_no_motion_has_no_gain_and_a_shorter_rail_lowers_the_amplitude_not_the_linearity() -> None:
    assert all(q.gain == 0.0 for q in omct("none", MotionLimits()))
    short = condition("S-Off").limits
    pts = omct("classical", short)
    assert all(q.limited == 0 for q in pts)
    assert pts[0].amplitude_mps2 < omct("classical", MotionLimits())[0].amplitude_mps2


def test_the_cli_prints_writes_json_and_a_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out, png = tmp_path / "omct.json", tmp_path / "omct.png"
    assert main(["omct", "--algorithm", "classical", "--json", str(out), "--plot", str(png)]) == 0
    doc = json.loads(out.read_text())
    assert len(doc["points"]) == 12 and doc["algorithm"] == "classical"
    assert png.read_bytes()[:4] == b"\x89PNG"
    assert "15.849" in capsys.readouterr().out
