"""Configuration: the shipped file is the documented defaults; bad values are named."""
import subprocess
import sys

import pytest

from ptdamp import configs
from ptdamp.service.config import Config, ConfigError, from_dict, load


def test_shipped_rig_config_is_the_defaults():
    cfg = load(configs.path("rig.toml"))
    assert cfg == Config(path=cfg.path)


@pytest.mark.parametrize("data,needle", [
    ({"plant": {"M_B": -1.0}}, "[plant] M_B = -1.0: allowed range [0.001, 10000] kg"),
    ({"controller": {"strategy": "magic"}}, "[controller] strategy = 'magic': must be one of"),
    ({"controller": {"period": "fast"}}, "[controller] period = 'fast': must be a number"),
    ({"controller": {"perod": 0.03}}, "[controller] perod: unknown field"),
    ({"plants": {}}, "[plants]: unknown section"),
    ({"scenario": {"case": 2.5}}, "[scenario] case = 2.5: must be an integer"),
    ({"scenario": {"case": 8}}, "[scenario] case = 8: allowed range [1, 7]"),
    ({"limits": {"u_min": 5.0}}, "[limits] u_min = 5.0: allowed range"),
    ({"weights": {"q_xb": float("nan")}}, "[weights] q_xb = nan: must be finite"),
    ({"controller": {"period": 0.003, "predict_step": 0.005}}, "predict_step = 0.005: must not exceed period"),
    ({"actuator": {"latch_delay": 0.01, "latch_window": 0.005}}, "latch_delay = 0.01: must be below latch_window"),
    ({"supervisor": {"held_trip": 0.0}}, "[supervisor] held_trip = 0.0: allowed range [0.001, 60] s"),
    ({"supervisor": {"held_clear": 1.5}}, "[supervisor] held_clear = 1.5: must be an integer"),
    ({"supervisor": {"authority": 0.0}}, "[supervisor] authority = 0.0: allowed range [0.01, 10000] N"),
    ({"service": {"lock_memory": 1}}, "[service] lock_memory = 1: must be true or false"),
    ({"bus": {"interface": "serial"}}, "[bus] interface = 'serial': must be one of"),
])
def test_bad_values_name_file_field_and_range(data, needle):
    with pytest.raises(ConfigError) as exc:
        from_dict(data, "rig.toml")
    assert str(exc.value).startswith("rig.toml: ")
    assert needle in str(exc.value)


def test_sections_override_only_what_they_name():
    cfg = from_dict({"weights": {"q_xb": 2e7}, "estimator": {"encoder": 1e-10}})
    assert cfg.controller.weights.q_xb == 2e7 and cfg.controller.weights.r_u == 1.0
    assert cfg.controller.estimator.encoder == 1e-10 and cfg.controller.noise.encoder == 1e-9


def test_check_config_command(tmp_path):
    good, bad, broken = tmp_path / "good.toml", tmp_path / "bad.toml", tmp_path / "broken.toml"
    good.write_text("[controller]\nperiod = 0.04\n")
    bad.write_text("[controller]\nv_max = -1\n")
    broken.write_text("[controller\n")
    run = lambda f: subprocess.run([sys.executable, "-m", "ptdamp.cli", "check-config", str(f)],
                                   capture_output=True, text=True)
    assert run(good).returncode == 0
    r = run(bad)
    assert r.returncode == 1 and f"{bad}: [controller] v_max = -1: allowed range" in r.stderr
    r = run(broken)
    assert r.returncode == 1 and "not valid TOML" in r.stderr
    r = run(tmp_path / "missing.toml")
    assert r.returncode == 1 and "no such file" in r.stderr


def test_to_toml_round_trips(tmp_path):
    import tomllib
    from dataclasses import replace

    from ptdamp.service.config import to_toml
    cfg = from_dict({"controller": {"strategy": "linear", "period": 0.04}, "weights": {"q_xb": 3.5e7},
                     "bus": {"interface": "virtual", "channel": "x\"y"}, "service": {"lock_memory": True}}, "a.toml")
    text = to_toml(cfg)
    assert from_dict(tomllib.loads(text), "a.toml") == cfg
    (tmp_path / "b.toml").write_text(text)
    assert replace(load(tmp_path / "b.toml"), path="a.toml") == cfg


def test_receive_timeouts_come_from_the_dbc_cycle_times_unless_the_file_sets_them(tmp_path):
    """10 cycle times (opendbc's rule), at least 20 ms; the controller's built-in defaults are
    what that rule gives for the shipped DBC, so Config() and an empty file agree."""
    from ptdamp.drivers import dbc

    cycles = dbc.cycle_times()
    assert cycles["BodyEncoder"] == 0.001 and cycles["DriverDemand"] == 0.01
    derived = from_dict({}).controller.limits
    assert derived.encoder_timeout == 0.02 and derived.demand_timeout == pytest.approx(0.1)
    assert derived == Config().controller.limits
    set_here = from_dict({"limits": {"encoder_timeout": 0.05}}).controller.limits
    assert set_here.encoder_timeout == 0.05 and set_here.demand_timeout == pytest.approx(0.1)
    slow = (configs.path("rig.dbc").read_text()
            .replace('BA_ "GenMsgCycleTime" BO_ 272 1;', 'BA_ "GenMsgCycleTime" BO_ 272 4;')
            .replace('BA_ "GenMsgCycleTime" BO_ 304 10;', 'BA_ "GenMsgCycleTime" BO_ 304 50;'))
    (tmp_path / "slow.dbc").write_text(slow)
    other = from_dict({"bus": {"dbc": str(tmp_path / "slow.dbc")}}).controller.limits
    assert other.encoder_timeout == pytest.approx(0.04) and other.demand_timeout == pytest.approx(0.5)
