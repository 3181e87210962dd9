"""`check-config`, `run` and the SIGHUP reload judge a file by one code path (service/checks.py):
every bad case below is refused by all three with the same line, and `run` never ends in a
traceback for a problem with its input."""
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ptdamp import configs
from ptdamp.service import checks, realtime
from ptdamp.service.config import ConfigError
from ptdamp.service.daemon import Daemon
from ptdamp.sim.service_process import ServiceProcess
from tests.fake_port import FakePort

DBC = configs.path("rig.dbc").read_text()


def _dbc(tmp: Path, name: str, old: str, new: str) -> str:
    assert old in DBC, old
    path = tmp / f"{name}.dbc"
    path.write_text(DBC.replace(old, new))
    return str(path)


def bad_cases(tmp: Path) -> dict[str, tuple[str, str]]:
    """name -> (the file's text, what its one line must say)."""
    other_rig = tmp / "other_rig.dbc"
    other_rig.write_text('VERSION ""\n\nBU_: ECU\n\nBO_ 100 WheelSpeeds: 8 ECU\n'
                         ' SG_ FL : 0|16@1+ (0.01,0) [0|250] "km/h" ECU\n')
    e2e = _dbc(tmp, "e2e", ' SG_ Counter : 8|4@1+ (1,0) [0|15] "" Controller',
               ' SG_ Counter : 12|4@1+ (1,0) [0|15] "" Controller')
    short = _dbc(tmp, "short", "BO_ 272 BodyEncoder: 8 Rig", "BO_ 272 BodyEncoder: 6 Rig")
    folder = tmp / "run.log"
    folder.mkdir()
    rows = {
        "no_such_dbc": ('[bus]\ndbc = "/nonexistent.dbc"\n', "[bus] dbc = '/nonexistent.dbc': no such file"),
        "renamed_message": (f'[bus]\ndbc = "{_dbc(tmp, "renamed", "BO_ 320 TorqueCommand", "BO_ 320 TorqueCmd")}"\n',
                            "no message TorqueCommand"),
        "another_rig": (f'[bus]\ndbc = "{other_rig}"\n', "no message BodyEncoder"),
        "not_a_dbc": (f'[bus]\ndbc = "{configs.path("rig.toml")}"\n', "does not load"),
        "missing_signal": (f'[bus]\ndbc = "{_dbc(tmp, "nosignal", " SG_ EngineSpeed ", " SG_ Rpm ")}"\n',
                           "CrankTrigger: no signal EngineSpeed"),
        "missing_trace_page": (f'[bus]\ndbc = "{_dbc(tmp, "nopage", " SG_ Hold m3 ", " SG_ Hold m7 ")}"\n',
                               "ControllerTrace page 3: no signal Hold"),
        "short_frame": (f'[bus]\ndbc = "{short}"\n',
                        "BodyEncoder: must be a classic CAN frame of 8 bytes"),
        "e2e_counter_moved": (f'[bus]\ndbc = "{e2e}"\n', "E2E profile 2 needs signal Counter at bit 8"),
        "limits_beyond_dbc": ("[limits]\nu_max = 100.0\n",
                              "[limits] u_max = 100.0: outside the DBC's TorqueCommand.Torque range [-65, 65] N"),
        "record_folder_missing": ('[bus]\nrecord = "/nonexistent/run.log"\n',
                                  "[bus] record = '/nonexistent/run.log': folder /nonexistent does not exist"),
        "record_not_crash_safe": ('[bus]\nrecord = "/var/lib/ptdamp/run.blf"\n',
                                  "[bus] record = '/var/lib/ptdamp/run.blf': run.blf: a live record is a candump log"),
        "record_format_unknown": (f'[bus]\nrecord = "{tmp / "run.pcap"}"\n', "no log format for .pcap"),
        "signal_too_short": (f'[bus]\ndbc = "{_dbc(tmp, "short_torque", " SG_ Torque : 16|16@1- ", " SG_ Torque : 16|8@1- ")}"\n',
                             "TorqueCommand.Torque: 8 bits signed at scale 0.002 cannot carry its range [-65, 65]"),
        "record_is_a_folder": (f'[bus]\nrecord = "{folder}"\n', f"[bus] record = '{folder}': {folder} is a folder"),
        "record_not_writable": ('[bus]\nrecord = "/proc/run.log"\n', "[bus] record = '/proc/run.log': "),
        "unknown_interface": ('[bus]\ninterface = "pcan"\n', "[bus] interface = 'pcan': must be one of"),
        "design_does_not_solve": ("[plant]\nK_G = 1e9\nm_G = 1e-4\n",
                                  "[plant] [weights] [noise] [controller] period: the SDC's control and estimator "
                                  "Riccati equations have no solution"),
        "toml_rule": ("[limits]\nslew = -1.0\n", "[limits] slew = -1.0: allowed range"),
    }
    return rows


def _write(tmp: Path, name: str, text: str) -> Path:
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def _reload(daemon: Daemon) -> None:
    """A SIGHUP's reload, waited for: the loop starts it at one period boundary and finishes it
    at the first after its check is done."""
    daemon.reloads.start(daemon.cfg.path)
    finish_reload(daemon)


def finish_reload(daemon: Daemon) -> None:
    """The reload's end, its check waited for (the loop does it at the first period boundary
    after the check is done)."""
    daemon.reloads.finish(daemon._apply, daemon.manager.ready, daemon._status_line)


def _cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "ptdamp.cli", *args], capture_output=True, text=True, timeout=60)


def test_every_bad_case_is_refused_by_check_config_and_by_run_with_the_same_line(tmp_path):
    """Each case's two commands are started side by side, one per core: each is a fresh
    interpreter that spends most of its second importing numpy and scipy (60 s in a row)."""
    from concurrent.futures import ThreadPoolExecutor

    cases = {name: (_write(tmp_path, name, text), needle) for name, (text, needle) in bad_cases(tmp_path).items()}
    with ThreadPoolExecutor(max_workers=os.cpu_count()) as pool:
        done = {name: (pool.submit(_cli, "check-config", str(path)), pool.submit(_cli, "run", "--config", str(path)))
                for name, (path, _) in cases.items()}
    for name, (path, needle) in cases.items():
        cc, run = (f.result() for f in done[name])
        assert cc.returncode == 1, (name, cc.stdout, cc.stderr)
        lines = [line for line in cc.stderr.splitlines() if line]
        assert any(needle in line and line.startswith(f"ptdamp: {path}: ") for line in lines), (name, cc.stderr)
        assert "Traceback" not in cc.stderr and "Warning" not in cc.stderr, (name, cc.stderr)
        assert run.returncode == 1 and "Traceback" not in run.stderr, (name, run.stderr)
        # the same lines, as the service logs them
        assert [line[len("ptdamp: "):] for line in lines] == [
            line[len("ERROR ptdamp.daemon: "):] for line in run.stderr.splitlines() if line.startswith("ERROR")], name


def test_every_check_that_fails_is_reported_not_just_the_first(tmp_path):
    renamed = _dbc(tmp_path, "renamed", "BO_ 320 TorqueCommand", "BO_ 320 TorqueCmd")
    path = _write(tmp_path, "many", f'[bus]\ndbc = "{renamed}"\nrecord = "/nonexistent/x.log"\n'
                                    "[plant]\nK_G = 1e9\nm_G = 1e-4\n")
    with pytest.raises(checks.CheckFailed) as exc:
        checks.check(str(path))
    assert len(exc.value.problems) == 3, exc.value.problems


def test_a_good_file_with_a_dbc_of_the_same_contract_at_other_ids_passes(tmp_path):
    moved = DBC.replace("BO_ 272 BodyEncoder", "BO_ 1296 BodyEncoder").replace("272 Position", "1296 Position")
    (tmp_path / "moved.dbc").write_text(moved)
    path = _write(tmp_path, "moved", f'[bus]\ndbc = "{tmp_path / "moved.dbc"}"\n')
    checked = checks.check(str(path))
    assert checked.codec.frame_id("body_position") == 1296
    assert _cli("check-config", str(path)).returncode == 0


def test_every_bad_case_is_refused_by_a_reload_and_the_running_configuration_stays(tmp_path, caplog):
    good = _write(tmp_path, "running", "[weights]\nq_xb = 2.0e7\n")
    daemon = Daemon(checks.check(str(good)), FakePort())
    k = daemon.controller.design.sdc.k.copy()
    cfg = daemon.cfg
    caplog.set_level(logging.ERROR, logger="ptdamp.daemon")
    for n, (name, (text, needle)) in enumerate(bad_cases(tmp_path).items(), start=1):
        good.write_text(text)
        caplog.clear()
        _reload(daemon)
        assert daemon.counts.reloads_refused == n and daemon.cfg is cfg, name
        assert (daemon.controller.design.sdc.k == k).all(), name
        with pytest.raises(ConfigError) as exc:
            checks.check(str(good))
        expected = [f"reload refused, running configuration kept: {line}" for line in str(exc.value).splitlines()]
        assert [r.getMessage() for r in caplog.records] == expected, name
        assert any(needle in line for line in expected), name
    good.write_text("[weights]\nq_xb = 1.0e8\n")
    _reload(daemon)
    assert daemon.counts.reloads == 1 and not (daemon.controller.design.sdc.k == k).all()


def test_a_reload_that_changes_the_bus_is_refused(tmp_path, caplog):
    path = _write(tmp_path, "running", "")
    daemon = Daemon(checks.check(str(path)), FakePort())
    path.write_text('[bus]\nchannel = "239.74.163.9"\n')
    caplog.set_level(logging.ERROR, logger="ptdamp.daemon")
    _reload(daemon)
    assert daemon.counts.reloads_refused == 1
    assert "[bus] differs from the running configuration; a bus change needs a restart" in caplog.text


def test_the_service_on_a_socketcan_channel_that_does_not_exist_waits_for_it(tmp_path):
    """check-config passes it with a warning (the service waits for the bus); the service runs,
    says bus down in its STATUS= line, never claims READY, and stops cleanly."""
    text = '[bus]\ninterface = "socketcan"\nchannel = "ptdampnone0"\n'
    cc = _cli("check-config", str(_write(tmp_path, "cc", text)))
    assert cc.returncode == 0 and "warning:" in cc.stderr and "ptdampnone0" in cc.stderr, cc.stderr
    service = ServiceProcess(tmp_path, text, name="waiting")
    try:
        assert service.wait_for("bus down", 15.0), service.log_text()
        time.sleep(1.0)  # past a few reopen attempts
        assert service.proc.poll() is None
        assert not any("READY=1" in m for m in service.drain())
        service.signal(signal.SIGTERM)
        assert service.proc.wait(10) == 0
    finally:
        service.close()
    log = service.log_path.read_text()
    assert "Traceback" not in log and "bus socketcan:ptdampnone0 down" in log, log


def test_design_reports_a_design_that_does_not_solve_in_one_line(tmp_path):
    text, needle = bad_cases(tmp_path)["design_does_not_solve"]
    path = _write(tmp_path, "design", text)
    out = _cli("design", "--config", str(path))
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert any(line.startswith(f"ptdamp: {path}: ") and needle in line for line in out.stderr.splitlines())


def test_a_start_under_an_inherited_real_time_policy_solves_at_normal_priority():
    """tests/vcan/run.sh runs its guest's command under chrt -f 50, and the service inherited
    it for its start-up solve, starving the rig on the guest's one CPU. Where this process may
    take SCHED_FIFO (root), a child started under it leaves it before anything is solved; its
    loop takes it back where the config asks for no priority (realtime_priority = 0), and
    keeps SCHED_OTHER where nothing was inherited."""
    code = """if True:
        import os
        from ptdamp.service import realtime
        left = realtime.leave_inherited()
        print(os.sched_getscheduler(0) == os.SCHED_OTHER, left, realtime.leave_inherited())
        print(realtime.apply(0, -1, False)[0], os.sched_getscheduler(0) == os.SCHED_OTHER)
        print(realtime.apply(0, -1, False, left)[0])
        print(os.sched_getscheduler(0) == os.SCHED_FIFO, os.sched_getparam(0).sched_priority)
    """
    try:
        with realtime.fifo(10) as line:
            if not line.endswith("ok"):
                pytest.skip(f"SCHED_FIFO not granted here: {line}")
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60).stdout
    except AttributeError:
        pytest.skip("no sched_setscheduler on this platform")
    assert out.splitlines() == [f"True Inherited(policy={os.SCHED_FIFO}, priority=10) None",
                                "SCHED_FIFO: not asked True",
                                "SCHED_FIFO: not asked; SCHED_FIFO priority 10, as started: ok",
                                "True 10"], out
