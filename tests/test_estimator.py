"""The switched Kalman filter tracks the true plant through a backlash crossing."""
import numpy as np

from ptdamp.service.control.estimator import SwitchedKalman
from ptdamp.service.control.model import VB, XE, XG, ExactStepper, equilibrium
from ptdamp.service.control.sdc import NoiseModel


def run_filter(plant, noise, n=600, seed=0):
    rng = np.random.default_rng(seed)
    st = ExactStepper(plant, 1e-4)
    kf = SwitchedKalman(plant, noise)
    x = equilibrium(plant, -3.0)
    kf.reset(0.0, x[0])
    errs = []
    for i in range(1, n):
        u = -3.0 if i < 100 else 3.0
        x = st.advance(x, u, 10)
        y = round((x[0] + rng.normal(0, 2e-6)) / 1e-5) * 1e-5
        kf.step(i * 1e-3, y, u)
        errs.append((kf.x - x).copy())
    return np.array(errs), x


def test_tracks_speed_and_gear_play_through_the_tip_in(plant):
    """The gear play is only weakly observable from the body position: right after the
    crossing its error is a third of the backlash, and it takes about a second to settle."""
    errs, x = run_filter(plant, NoiseModel(0.01, 0.01, 1.2e-11), n=3000)
    assert x[XE] - x[XG] > plant.delta  # crossed to the drive side
    rms = lambda e: float(np.sqrt(np.mean(e ** 2)))
    play = errs[:, XE] - errs[:, XG]
    assert rms(errs[200:, VB]) < 1e-3  # m/s; the tip-in moves the body at ~0.1 m/s
    assert rms(play[100:600]) < 0.5 * plant.delta
    assert rms(play[1500:]) < 0.02 * plant.delta


def test_sensor_true_noise_model_beats_the_design_weight(plant):
    """Why the estimator has its own noise section: the H2 design's encoder variance
    (1e-9 m^2, 16x the real counts) leaves a worse velocity estimate."""
    good, _ = run_filter(plant, NoiseModel(0.01, 0.01, 1.2e-11))
    design, _ = run_filter(plant, NoiseModel(1.0, 1.0, 1e-9))
    rms = lambda e: np.sqrt(np.mean(e[150:, VB] ** 2))
    assert rms(good) < rms(design)


def test_irregular_intervals_use_their_own_discretisation(plant):
    kf = SwitchedKalman(plant, NoiseModel(0.01, 0.01, 1.2e-11))
    kf.reset(0.0, -0.02)
    for t in (0.00097, 0.00203, 0.00299):
        kf.step(t, -0.02, -3.0)
    assert kf.t == 0.00299
    assert np.all(np.isfinite(kf.x))
