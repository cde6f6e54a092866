"""Reference families: values as specified and derivatives consistent with them."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadfdi.sim.references import Reference, ReferenceKind

KINDS = {
    "paper": Reference(ReferenceKind.PAPER),
    "sines": Reference(ReferenceKind.SINES, amplitude=(1, 0.5, 0.5, 0.8), period_s=(40, 55, 35, 60),
                       phase=(0, 1, 2, 0.5), offset=(2, 0, 0, 0)),
    "random": Reference(ReferenceKind.RANDOM, amplitude=(1, 0.4, 0.4, 0.8), bandwidth_hz=(0.05, 0.1, 0.1, 0.05),
                        offset=(2, 0, 0, 0)),
}


@pytest.mark.parametrize("name", list(KINDS))
def test_derivative_matches_finite_differences(name: str) -> None:
    t = np.linspace(0, 200, 20001)
    ref, dref = KINDS[name].evaluate(t, seed=4)
    numeric = np.gradient(ref, t, axis=0)
    np.testing.assert_allclose(dref[1:-1], numeric[1:-1], atol=2e-4)


def test_paper_reference_is_eq_26() -> None:
    t = np.array([7.3])
    ref, _ = KINDS["paper"].evaluate(t)
    a = 3 * math.pi / 8
    s, c = math.sin(math.pi * 7.3 / 15), math.cos(math.pi * 7.3 / 15)
    np.testing.assert_allclose(ref[0], [a * math.cos(7.3 / 20) * s, a * math.sin(7.3 / 25) * s,
                                        a * math.cos(7.3 / 15) * s, a * math.sin(7.3 / 15) * c])


def test_random_is_seeded_bounded_and_band_limited() -> None:
    t = np.arange(0, 600, 0.1)
    a, _ = KINDS["random"].evaluate(t, seed=1)
    b, _ = KINDS["random"].evaluate(t, seed=1)
    c, _ = KINDS["random"].evaluate(t, seed=2)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    assert np.all(np.abs(a - [2, 0, 0, 0]) <= np.array([1, 0.4, 0.4, 0.8]) + 1e-12)
    spectrum = np.abs(np.fft.rfft(a[:, 1] - a[:, 1].mean()))
    freq = np.fft.rfftfreq(t.size, 0.1)
    assert spectrum[freq > 0.2].max() < 0.05 * spectrum.max()  # nothing above twice the 0.1 Hz band


def test_steps_hold_each_row_from_its_time() -> None:
    ref = Reference(ReferenceKind.STEPS, steps=((5, 1, 0.1, 0, 0), (10, 2, 0, -0.1, 0.3)))
    values, dvalues = ref.evaluate(np.array([0.0, 5.0, 9.99, 10.0, 50.0]))
    np.testing.assert_array_equal(values[:, 0], [1, 1, 1, 2, 2])
    np.testing.assert_array_equal(values[3], [2, 0, -0.1, 0.3])
    assert not dvalues.any()


def test_hover_is_constant() -> None:
    values, dvalues = Reference(ReferenceKind.HOVER, offset=(3, 0.1, 0, 1)).evaluate(np.arange(5.0))
    np.testing.assert_array_equal(values, np.tile([3, 0.1, 0, 1], (5, 1)))
    assert not dvalues.any()
