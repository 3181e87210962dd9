"""An excitation run over a real bus interface, identified by the CLI: the path a rig engineer
takes, with the truth known (the virtual rig plays a plant the service's model is not)."""
from __future__ import annotations

import subprocess
import sys
import pytest

from ptdamp.service.config import load
from ptdamp.sim.identify import trial

from .identify_logs import ROOT, excite_config


@pytest.mark.realtime
def test_an_excitation_run_over_the_bus_identifies_the_rigs_plant(tmp_path):
    """18 s of excitation over udp_multicast against a rig playing all_three (M_B +20 %, K_D
    -20 %, twice the play): the service's own record, identified by `ptdamp identify`, gives a
    configuration whose [plant] is within the issue's bounds of the rig's. The latch instants
    come from the actuator's reports, so a run the host spoils (late answers, missed updates)
    is still a run of known forces: its bounds are not loosened for it. One start and 18 s keep
    it to about 40 s of CI's real-time half; bench/identify_accuracy.py judges 30 s runs."""
    cfg = excite_config(1, duration=18.0)
    truth = cfg.plant.scaled(**trial.PLANTS["all_three"])
    log = trial.record(cfg, truth, 1, tmp_path)
    out = tmp_path / "identified.toml"
    got = subprocess.run([sys.executable, "-m", "ptdamp.cli", "identify", str(log), "--config",
                          str(ROOT / "configs" / "excite.toml"), "--out", str(out),
                          "--starts", "1"],  # every start ends at the same point (docs/identification.md); CI's time
                         capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert got.returncode == 0, got.stderr
    identified = load(out)
    for name in trial.TIGHT:
        assert abs(getattr(identified.plant, name) / getattr(truth, name) - 1) <= trial.TIGHT_TOL, (name, got.stdout)
    assert abs(identified.plant.C_D / truth.C_D - 1) <= trial.LOOSE_TOL, got.stdout
    assert abs(identified.plant.delta - truth.delta) <= cfg.encoder.resolution, got.stdout
    # the written file is the service's configuration to run, with the damping strategy back
    assert identified.controller.strategy == "six_rule"
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert "simulation fit" in out.read_text()  # the report in the file's comment block
