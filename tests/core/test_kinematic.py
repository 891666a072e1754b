"""The synthetic kinematic trial generator: exact constraints, noise, clock, force, switch."""

from __future__ import annotations

import math

import numpy as np
import pytest

from propid.core.errors import ConfigError
from propid.core.model.properties import Contact, Geometry
from propid.core.model.regressors import MODELS
from propid.core.sim.kinematic import PERIOD_NS, KinematicConfig, kinematic_stream, kinematic_trial

ACTIVE = {
    2: [Contact.CORNER_ON_TABLE],
    3: [Contact.HOLE_CORNER_ON_PEG_SIDE],
    4: [Contact.HOLE_CORNER_ON_PEG_SIDE, Contact.PEG_CORNER_ON_RIGHT_WALL],
    5: [Contact.PEG_CORNER_ON_RIGHT_WALL, Contact.PEG_CORNER_ON_BOTTOM],
    6: [Contact.PEG_SIDE_ON_RIGHT_WALL, Contact.PEG_CORNER_ON_BOTTOM],
}
SLOPED = Geometry(table_slope=0.06, hole_corner_y=0.06 * 0.053 - 0.080)


@pytest.mark.parametrize("geometry", [Geometry(), SLOPED])
def test_exact_samples_satisfy_every_active_constraint(geometry: Geometry) -> None:
    tr = kinematic_trial(KinematicConfig(noise=False, geometry=geometry, retry=True))
    props = geometry.as_properties()
    for sample, lab in zip(tr.samples, tr.subtask, strict=True):
        th = sample.theta
        for contact in ACTIVE.get(int(lab), []):
            m = MODELS[contact]
            q = tuple(props[k] for k in m.residual_needs)
            r2 = m.residual(sample.x, sample.y, math.cos(th), math.sin(th), th, q)
            assert r2 < 1e-28, (lab, contact)


def test_sequence_clock_force_and_switch() -> None:
    tr = kinematic_trial(KinematicConfig(seed=4))
    labels = [int(v) for k, v in enumerate(tr.subtask) if k == 0 or v != tr.subtask[k - 1]]
    assert labels == [1, 2, 3, 4, 5, 6, 7]
    stamps = np.array([s.stamp_ns for s in tr.samples])
    assert np.all(np.diff(stamps) == PERIOD_NS)
    fy = np.array([s.fy for s in tr.samples])
    contact = (tr.subtask >= 2) & (tr.subtask <= 6)
    # after the ~0.1 s force ramp, contact means fy < −0.2 N; free motion is near zero
    settled = contact & np.r_[False, False, False, False, contact[:-4]]
    assert np.all(fy[settled] < -0.2)
    assert np.all(np.abs(fy[tr.subtask == 1]) < 0.2)
    sw = np.array([s.switch for s in tr.samples])
    changes = np.nonzero(np.diff(tr.subtask))[0] + 1
    presses = np.nonzero(np.diff(sw.astype(int)) == 1)[0] + 1
    assert len(presses) == len(changes)
    lag = (presses - changes) * PERIOD_NS * 1e-9
    assert np.all((lag >= 0.15 - 0.011) & (lag <= 0.4 + 0.011))


def test_noise_is_quantised_and_seeded() -> None:
    a = kinematic_trial(KinematicConfig(seed=7))
    b = kinematic_trial(KinematicConfig(seed=7))
    c = kinematic_trial(KinematicConfig(seed=8))
    assert a.samples == b.samples
    assert a.samples != c.samples
    q = 3e-5
    x = np.array([s.x for s in a.samples])
    assert np.allclose(np.round(x / q) * q, x, atol=1e-12)
    exact = kinematic_trial(KinematicConfig(seed=7, noise=False))
    dx = x - np.array([s.x for s in exact.samples])
    assert 0.005e-3 < float(np.std(dx)) < 0.03e-3


def test_retry_labels_and_stream() -> None:
    tr = kinematic_trial(KinematicConfig(retry=True))
    labels = [int(v) for k, v in enumerate(tr.subtask) if k == 0 or v != tr.subtask[k - 1]]
    assert labels == [1, 2, 3, 1, 2, 3, 4, 5, 6, 7]
    samples = list(kinematic_stream(3, seed=1))
    stamps = [s.stamp_ns for s in samples]
    assert stamps == sorted(set(stamps))
    assert len(samples) == 3 * len(kinematic_trial(KinematicConfig()).samples)


def test_config_checks() -> None:
    with pytest.raises(ConfigError, match="hole_corner_y"):
        KinematicConfig(geometry=Geometry(hole_corner_y=-0.07))
    with pytest.raises(ConfigError, match="slide_s"):
        KinematicConfig(slide_s=0.5)


def test_the_uncalibrated_rigs_wrench_and_deflection() -> None:
    """``KinematicConfig``'s uncalibrated rig: without noise, the measured pose is the exact
    one displaced along the force estimate (c·fx, c·fy, c_θ·τ), the push varies ±40 % about
    its mean, friction acts on the slide only; outliers off leave a trial as it was."""
    exact = kinematic_trial(KinematicConfig(noise=False))
    rig = kinematic_trial(KinematicConfig(noise=False, push_variation=0.4, push_hz=0.5,
                                          friction=0.2, compliance=2e-4,
                                          angular_compliance=0.05))  # fmt: skip
    cols = ("x", "y", "theta", "fx", "fy", "torque")
    a, b = (np.array([[getattr(s, k) for k in cols] for s in t.samples]) for t in (exact, rig))
    np.testing.assert_allclose(b[:, 0], a[:, 0] + 2e-4 * b[:, 3], rtol=0, atol=1e-15)
    np.testing.assert_allclose(b[:, 1], a[:, 1] + 2e-4 * b[:, 4], rtol=0, atol=1e-15)
    np.testing.assert_allclose(b[:, 2], a[:, 2] + 0.05 * b[:, 5], rtol=0, atol=1e-15)
    slide = rig.subtask == 2
    assert np.all(b[~slide, 3] == 0.0) and np.any(b[slide, 3] != 0.0)
    loaded = a[:, 4] < -0.99  # the 1 N push, ramped up
    ratio = b[loaded, 4] / a[loaded, 4]
    assert ratio.min() == pytest.approx(0.6, abs=0.01)
    assert ratio.max() == pytest.approx(1.4, abs=0.01)
    plain, off = (kinematic_trial(KinematicConfig(seed=3, outliers=o)) for o in (0.0, 0.0))
    assert [s.x for s in plain.samples] == [s.x for s in off.samples]
    noisy = kinematic_trial(KinematicConfig(seed=3, outliers=0.05))
    jumps = np.abs([p.x - q.x for p, q in zip(noisy.samples, plain.samples, strict=True)])
    assert 0.02 < np.mean(jumps > 1e-4) < 0.08  # 5 % of the samples, errors of 2 mm std
    with pytest.raises(ConfigError, match="push_variation"):
        KinematicConfig(push_variation=1.0)
    with pytest.raises(ConfigError, match="outliers"):
        KinematicConfig(outliers=-0.1)
