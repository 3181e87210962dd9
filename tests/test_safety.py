"""Every safety rule as plain calls, in the manner of panda's safety tests: the limits are class
constants, so a change to a limit or to a rule fails a test that names it."""
import math

import pytest

from ptdamp import configs
from ptdamp.service.config import load
from ptdamp.service.control import safety
from ptdamp.service.control.safety import Fault, Limits, Mode


class TestSafety:
    U_MIN, U_MAX = -50.0, 50.0  # N
    SLEW = 20.0  # N per update
    ENCODER_TIMEOUT = 0.02  # s
    DEMAND_TIMEOUT = 0.1  # s
    DEMAND_RAMP = 20.0  # N/s
    LIMITS = Limits(U_MIN, U_MAX, SLEW, ENCODER_TIMEOUT, DEMAND_TIMEOUT, DEMAND_RAMP)
    # the wire contract of ControllerStatus.Faults (docs/bus.md)
    FAULT_BITS = {"ENCODER_TIMEOUT": 1, "DEMAND_TIMEOUT": 2, "CLAMPED": 4, "SLEW_LIMITED": 8, "BUS": 16, "OVERRUN": 32,
                  "TIMING": 64, "DIVERGED": 128}

    def test_the_built_in_and_shipped_limits_are_these(self):
        assert Limits() == self.LIMITS
        assert load(configs.path("rig.toml")).controller.limits == self.LIMITS

    def test_fault_bits_are_the_bus_contract(self):
        assert {f.name: f.value for f in Fault if f is not Fault.NONE} == self.FAULT_BITS

    # --- what may reach the actuator ---------------------------------------------------------
    def test_a_command_above_the_maximum_is_clamped(self):
        assert safety.limit(self.U_MAX + 0.001, None, self.LIMITS) == (self.U_MAX, Fault.CLAMPED)

    def test_a_command_below_the_minimum_is_clamped(self):
        assert safety.limit(self.U_MIN - 7.0, None, self.LIMITS) == (self.U_MIN, Fault.CLAMPED)

    def test_the_limits_themselves_pass_unchanged(self):
        for u in (self.U_MIN, 0.0, self.U_MAX):
            assert safety.limit(u, None, self.LIMITS) == (u, Fault.NONE)

    def test_a_step_up_beyond_the_slew_limit_is_cut_to_it(self):
        assert safety.limit(10.0 + self.SLEW + 5.0, 10.0, self.LIMITS) == (10.0 + self.SLEW, Fault.SLEW_LIMITED)

    def test_a_step_down_beyond_the_slew_limit_is_cut_to_it(self):
        assert safety.limit(-30.0, 0.0, self.LIMITS) == (-self.SLEW, Fault.SLEW_LIMITED)

    def test_a_step_of_exactly_the_slew_limit_passes(self):
        assert safety.limit(5.0 + self.SLEW, 5.0, self.LIMITS) == (5.0 + self.SLEW, Fault.NONE)

    def test_the_first_command_has_no_slew_limit(self):
        assert safety.limit(self.U_MAX, None, self.LIMITS) == (self.U_MAX, Fault.NONE)

    def test_the_clamp_applies_after_the_slew_limit(self):
        u, faults = safety.limit(self.U_MAX + 40.0, self.U_MAX - 5.0, self.LIMITS)
        assert u == self.U_MAX and faults == Fault.SLEW_LIMITED | Fault.CLAMPED

    # --- the mode ------------------------------------------------------------------------------
    def test_active_while_the_encoder_is_fresh(self):
        assert safety.mode(0.0, self.ENCODER_TIMEOUT, self.LIMITS) is Mode.ACTIVE  # the boundary is fresh

    def test_fallback_once_the_encoder_is_older_than_its_timeout(self):
        assert safety.mode(0.0, self.ENCODER_TIMEOUT + 1e-9, self.LIMITS) is Mode.FALLBACK

    def test_fallback_before_any_encoder_frame(self):
        assert safety.mode(None, 0.0, self.LIMITS) is Mode.FALLBACK

    def test_feedback_only_while_active_and_from_a_valid_tick(self):
        assert safety.feedback_allowed(Mode.ACTIVE, True)
        assert not safety.feedback_allowed(Mode.ACTIVE, False)
        assert not safety.feedback_allowed(Mode.FALLBACK, True)
        assert not safety.feedback_allowed(Mode.OFF, True)

    # --- the inputs' faults ---------------------------------------------------------------------
    def test_an_old_encoder_sets_its_fault(self):
        assert safety.input_faults(0.0, 0.0, self.ENCODER_TIMEOUT * 1.5, self.LIMITS) == Fault.ENCODER_TIMEOUT

    def test_a_silent_sequencer_sets_its_fault(self):
        t = self.DEMAND_TIMEOUT + 0.001
        assert safety.input_faults(t, 0.0, t, self.LIMITS) == Fault.DEMAND_TIMEOUT

    def test_no_input_yet_sets_both(self):
        assert safety.input_faults(None, None, 0.0, self.LIMITS) == Fault.ENCODER_TIMEOUT | Fault.DEMAND_TIMEOUT

    def test_fresh_inputs_set_none(self):
        assert safety.input_faults(0.0, 0.0, self.ENCODER_TIMEOUT, self.LIMITS) == Fault.NONE

    # --- the demand ----------------------------------------------------------------------------
    def test_the_demand_holds_until_its_timeout(self):
        assert safety.effective_demand(12.0, 0.0, self.DEMAND_TIMEOUT, self.LIMITS) == 12.0

    @pytest.mark.parametrize("force", [12.0, -12.0])
    def test_then_it_ramps_to_zero_at_the_ramp_rate(self, force):
        late = 0.25
        got = safety.effective_demand(force, 1.0, 1.0 + self.DEMAND_TIMEOUT + late, self.LIMITS)
        assert got == pytest.approx(math.copysign(abs(force) - self.DEMAND_RAMP * late, force))

    @pytest.mark.parametrize("force", [3.0, -3.0])
    def test_the_ramp_stops_at_zero_and_never_crosses_it(self, force):
        assert safety.effective_demand(force, 0.0, self.DEMAND_TIMEOUT + 10.0, self.LIMITS) == 0.0

    def test_no_demand_yet_is_zero_force(self):
        assert safety.effective_demand(5.0, None, 3.0, self.LIMITS) == 0.0
