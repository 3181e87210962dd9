"""The switched Kalman filter tracks the true plant through a backlash crossing, and its
written-out step is filterpy's general one."""
import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from ptdamp.service.control.estimator import SwitchedKalman
from ptdamp.service.control.model import (VB, XE, XG, ExactStepper, backlash_offset, equilibrium, input_matrix,
                                          noise_matrix, region, system_matrix, zoh)
from ptdamp.service.control.sdc import NoiseModel, noise_integral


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


def filterpy_twin(plant, noise):
    """The same switched filter as filterpy's KalmanFilter runs it (Joseph-form update, a 1x1
    innovation inverted as a matrix): the oracle for the written-out step."""
    kf = KalmanFilter(dim_x=6, dim_z=1, dim_u=2)
    kf.H, kf.R = np.eye(1, 6, 0), np.array([[noise.encoder]])
    a = {sw: system_matrix(plant, sw) for sw in (0, 1)}
    b, g = input_matrix(plant), noise_matrix(plant)

    def step(dt, x_b, u, reg):
        sw = int(reg != 0)
        phi, gam = zoh(a[sw], b, dt)
        kf.predict(u=np.array([u, backlash_offset(plant, reg)]), B=gam, F=phi,
                   Q=noise_integral(a[sw], g, noise.intensity, dt))
        kf.update(np.array([x_b]))
    return kf, step


@pytest.mark.parametrize("seed", range(12))
def test_the_written_out_step_is_filterpys_kalman_filter(plant, seed):
    """Over random intervals (some irregular, some outages), forces that cross the backlash
    and noisy samples, the estimate and the covariance stay those of filterpy's general
    filter run on the same switched model (the twin takes each step's backlash region from
    ours: a decision within rounding of the boundary could go either way in either filter).
    The two differ in rounding only (a rank-one update against the Joseph form): within a
    millionth of the filter's own standard deviation (about 3e-8 seen), where a wrong
    formula, gain or discretisation shows at the size of that deviation."""
    rng = np.random.default_rng(seed)
    noise = NoiseModel(*rng.uniform(0.005, 0.05, 2), float(rng.uniform(5e-12, 5e-11)))
    ours = SwitchedKalman(plant, noise)
    ours.reset(0.0, -0.02)
    twin, twin_step = filterpy_twin(plant, noise)
    twin.x, twin.P = ours.x.copy(), ours.P.copy()
    st, x, t = ExactStepper(plant, 1e-5), ours.x.copy(), 0.0
    switches, worst_x, worst_p = 0, 0.0, 0.0
    for i in range(400):
        n = int(rng.choice([100, 100, 100, 97, 103, 250, 2000]))  # in 10 us quanta
        u = float(rng.choice([-3.0, 3.0])) if i % 50 == 0 or i == 0 else u
        x = st.advance(x, u, n)
        t = round(t + n * 1e-5, 10)
        y = float(x[0] + rng.normal(0, 2e-6))
        before = region(ours.x[XE] - ours.x[XG], plant.delta)
        ours.step(t, y, u)
        twin_step(n * 1e-5, y, u, before)
        switches += region(ours.x[XE] - ours.x[XG], plant.delta) != before
        sd = np.sqrt(np.diag(twin.P))
        worst_x = max(worst_x, float(np.max(np.abs(ours.x - twin.x) / sd)))
        worst_p = max(worst_p, float(np.max(np.abs(ours.P - twin.P) / np.outer(sd, sd))))
    assert switches >= 4  # the runs crossed the backlash, both filters alike
    assert worst_x < 1e-6 and worst_p < 1e-6
