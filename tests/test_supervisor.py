"""Every supervisor rule as plain calls, in the manner of panda's safety tests: the thresholds
are class constants, so a change to a threshold or a rule fails a test that names it."""
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ptdamp import configs
from ptdamp.service.config import load
from ptdamp.service.control import supervisor
from ptdamp.service.control.safety import Fault
from ptdamp.service.control.supervisor import Degrade, Supervisor, SupervisorSettings


class TestSupervisor:
    WINDOW = 20  # updates
    MISS_TRIP, MISS_CLEAR = 0.2, 0.05
    LATENCY_TRIP = 0.8  # of the latch window
    LATCH_WINDOW = 0.005  # s, [actuator] latch_window
    LOSS_TRIP, LOSS_SPAN = 3, 1.0
    ENVELOPE = 0.025  # m
    LIMITED_FOR = 0.2  # s
    RECOVER_AFTER = 1.0  # s
    GENTLE_GAIN = 0.5
    HELD_TRIP, HELD_CLEAR = 0.19, 2  # s since the last latch, updates latched in a row
    AUTHORITY = 6.0  # N from the demand, in the modes that keep some feedback
    SETTINGS = SupervisorSettings(enabled=True, window=WINDOW, miss_trip=MISS_TRIP, miss_clear=MISS_CLEAR,
                                  latency_trip=LATENCY_TRIP, loss_trip=LOSS_TRIP, loss_span=LOSS_SPAN,
                                  envelope=ENVELOPE, limited_for=LIMITED_FOR, recover_after=RECOVER_AFTER,
                                  gentle_gain=GENTLE_GAIN, held_trip=HELD_TRIP, held_clear=HELD_CLEAR,
                                  authority=AUTHORITY, latch_window=LATCH_WINDOW)
    DT = 0.04  # s between updates

    def sup(self) -> Supervisor:
        return Supervisor(self.SETTINGS)

    def updates(self, s: Supervisor, n: int, missed_every: int = 0, t0: float = 0.0) -> float:
        """n updates, every `missed_every`-th missed; returns the instant after the last."""
        t = t0
        for i in range(n):
            s.outcome(t, missed=bool(missed_every) and i % missed_every == 0)
            t += self.DT
        return t

    def test_the_built_in_and_shipped_thresholds_are_these(self):
        assert SupervisorSettings() == self.SETTINGS
        assert load(configs.path("rig.toml")).controller.supervisor == self.SETTINGS

    def test_fault_bits_of_the_rules(self):
        assert supervisor.faults(("timing",)) == Fault.TIMING
        assert supervisor.faults(("latency", "loss")) == Fault.TIMING
        assert supervisor.faults(("envelope", "limited")) == Fault.DIVERGED
        assert supervisor.faults(("held",)) == Fault.TIMING
        assert supervisor.faults(()) == Fault.NONE
        assert supervisor.rule_bits(("timing", "held")) == 1 | 64 and supervisor.rule_bits(()) == 0

    def test_the_docs_tables_of_the_rules_are_the_rule_table(self):
        """docs/control.md's table (rule, mode, fault bit) and docs/bus.md's SupervisorStatus.Rules
        bits, read from the files: a rule changed in RULES and not in the docs fails here."""
        import re
        from pathlib import Path

        docs = Path(__file__).resolve().parents[1] / "docs"
        rows = re.findall(r"^\| (\w+) \| .* \| ([\w -]+) \| (\d+) \|$", (docs / "control.md").read_text(), re.M)
        table = {name: (mode.replace("-", " "), int(bit)) for name, mode, bit in rows if name in supervisor.RULE}
        assert table == {r.name: (r.degrade.name.lower().replace("_", " "), int(r.fault))
                         for r in supervisor.RULES}
        bits = re.search(r"a bit per rule that holds: ([^(]+)\(", (docs / "bus.md").read_text())[1]
        assert [(int(b), n) for b, n in re.findall(r"(\d+) (\w+)", bits)] == \
               [(1 << i, r.name) for i, r in enumerate(supervisor.RULES)]

    # --- timing: the share of missed updates -------------------------------------------------
    def test_a_fifth_of_the_window_missed_trips_the_expected_hold_law(self):
        s = self.sup()
        self.updates(s, self.WINDOW, missed_every=5)  # 4 of 20 = 0.2
        assert s.active() == ("timing",) and s.degrade() is Degrade.EXPECTED_HOLD
        assert s.miss_share() == pytest.approx(0.2)
        assert s.trips["timing"] == 1 and s.counts["missed"] == 4

    def test_between_bursts_the_law_plans_for_the_long_run_rate(self):
        """5 misses, then 30 updates latched: the window (20) has forgotten the burst, the rate
        (1 - 0.98^5) 0.98^30 has not; fault-free, both stay 0."""
        s = self.sup()
        t = self.updates(s, 5, missed_every=1)
        self.updates(s, 30, t0=t)
        rate = (1.0 - (1.0 - supervisor.MISS_RATE_GAIN) ** 5) * (1.0 - supervisor.MISS_RATE_GAIN) ** 30
        assert sum(s.outcomes) == 0 and s.miss_share() == pytest.approx(rate) and rate > 0.05
        assert s.copy().miss_share() == s.miss_share()  # a reload goes on from it
        clean = self.sup()
        self.updates(clean, 100)
        assert clean.miss_share() == 0.0

    def test_just_under_a_fifth_does_not(self):
        s = self.sup()
        for i in range(self.WINDOW):
            s.outcome(i * self.DT, missed=i in (3, 9, 15))  # 3 of 20 = 0.15
        assert s.active() == ()

    def test_a_short_history_does_not_trip(self):
        s = self.sup()
        for i in range(self.WINDOW - 1):
            s.outcome(i * self.DT, missed=True)
        assert s.active() == ("held",)  # the held rule's evidence is the hold, not a window

    def test_late_latches_inside_the_window_are_counted_but_do_not_trip(self):
        s = self.sup()
        for i in range(self.WINDOW):
            s.outcome(i * self.DT, missed=False, late=True)
        assert s.active() == () and s.counts["late"] == self.WINDOW

    def test_timing_clears_only_below_the_clear_share_held_for_recover_after(self):
        s = self.sup()
        t = self.updates(s, self.WINDOW, missed_every=1)
        # 19 good updates: the share falls to 1/20 = MISS_CLEAR at the last, good from then on
        t = self.updates(s, self.WINDOW - 1, t0=t)
        assert s.active() == ("timing",)
        t = self.updates(s, int(self.RECOVER_AFTER / self.DT) - 1, t0=t)
        assert s.active() == ("timing",)  # good for less than RECOVER_AFTER
        self.updates(s, 2, t0=t)
        assert s.active() == ()

    def test_misses_above_the_clear_share_during_recovery_restart_it(self):
        s = self.sup()
        t = self.updates(s, self.WINDOW, missed_every=2)
        t = self.updates(s, self.WINDOW + 10, t0=t)  # good for 0.4 s of its recovery
        t = self.updates(s, 2, missed_every=1, t0=t)  # 2 of 20 > MISS_CLEAR: recovery starts again
        self.updates(s, int(self.RECOVER_AFTER / self.DT) - 2, t0=t)
        assert s.active() == ("timing",)  # without the restart it would have cleared by now

    # --- held: one force held too long ------------------------------------------------------
    def test_a_miss_held_trip_after_the_last_latch_falls_back_to_feed_forward(self):
        s = self.sup()
        s.outcome(0.0, missed=False)
        for t in (0.04, 0.08, 0.12):
            s.outcome(t, missed=True)
        assert s.active() == ()  # held 0.12 s so far
        s.outcome(self.HELD_TRIP + 0.01, missed=True)
        assert s.active() == ("held",) and s.degrade() is Degrade.FEED_FORWARD
        assert s.trips["held"] == 1 and supervisor.faults(s.active()) == Fault.TIMING

    def test_the_hold_is_timed_from_the_last_latch_not_from_the_misses(self):
        s = self.sup()
        s.outcome(0.0, missed=False)
        s.outcome(0.10, missed=True)
        s.outcome(0.12, missed=False)  # latched: the hold starts again
        s.outcome(0.12 + self.HELD_TRIP - 0.001, missed=True)
        assert s.active() == ()
        s.outcome(0.12 + self.HELD_TRIP, missed=True)
        assert s.active() == ("held",)

    def test_the_first_report_starts_the_clock(self):
        """Before any report there is no latch to time from; the first one, missed or not, is."""
        s = self.sup()
        s.outcome(5.0, missed=True)
        s.outcome(5.0 + self.HELD_TRIP - 0.01, missed=True)
        assert s.active() == ()
        s.outcome(5.0 + self.HELD_TRIP, missed=True)
        assert s.active() == ("held",)

    def test_held_clears_after_held_clear_latches_in_a_row_without_waiting_recover_after(self):
        s = self.sup()
        s.outcome(0.0, missed=False)
        s.outcome(0.2, missed=True)
        s.outcome(0.24, missed=False)
        s.outcome(0.28, missed=True)  # not a held miss (0.04 s), but it breaks the row
        s.outcome(0.32, missed=False)
        assert s.active() == ("held",)
        s.outcome(0.36, missed=False)  # the second in a row, 0.16 s after the trip
        assert s.active() == () and s.trips["held"] == 1

    def test_a_held_miss_while_held_keeps_it_and_is_not_a_new_trip(self):
        s = self.sup()
        s.outcome(0.0, missed=False)
        s.outcome(0.2, missed=True)
        s.outcome(0.24, missed=False)
        s.outcome(0.24 + self.HELD_TRIP, missed=True)
        s.outcome(0.48, missed=False)
        assert s.active() == ("held",) and s.trips["held"] == 1
        s.sample(0.49, 0.0)  # other evidence does not clear it
        assert s.active() == ("held",)

    def test_random_misses_at_30_percent_hold_for_held_trip_rarely(self):
        """Five misses in a row at the rig's 40 ms are 0.2 s held: at 30 % independent misses
        that is 1 update in 600 or so, so the rule is for runs of misses, not for their share."""
        import random
        rnd = random.Random(7)
        s = self.sup()
        for k in range(6000):
            s.outcome(k * self.DT, missed=rnd.random() < 0.3)
        assert 3 <= s.trips["held"] <= 25

    # --- latency: the service's own answer time ----------------------------------------------
    def test_median_latency_above_the_trip_share_of_the_window_trips_gentle(self):
        s = self.sup()
        for i in range(self.WINDOW):
            s.answered(i * self.DT, self.LATENCY_TRIP * self.LATCH_WINDOW * (1.2 if i % 2 else 1.01))
        assert s.active() == ("latency",) and s.degrade() is Degrade.GENTLE

    def test_a_few_slow_answers_do_not_trip_latency(self):
        s = self.sup()
        for i in range(self.WINDOW):
            s.answered(i * self.DT, 0.99 * self.LATCH_WINDOW if i < self.WINDOW // 2 - 1 else 1e-4)
        assert s.active() == ()

    # --- starved: the service's own answers past the latch window ------------------------------
    def answers(self, s: Supervisor, n: int, past_every: int = 0, t0: float = 0.0) -> float:
        """n answers, every `past_every`-th just past the latch window, the rest fast."""
        t = t0
        for i in range(n):
            s.answered(t, 1.01 * self.LATCH_WINDOW if past_every and i % past_every == 0 else 1e-4)
            t += self.DT
        return t

    def test_a_fifth_of_the_answers_past_the_latch_window_falls_back_to_feed_forward(self):
        s = self.sup()
        self.answers(s, self.WINDOW, past_every=5)  # 4 of 20
        assert s.active() == ("starved",) and s.degrade() is Degrade.FEED_FORWARD
        assert s.trips["starved"] == 1 and not s.plans_for_misses()
        assert supervisor.faults(s.active()) == Fault.TIMING

    def test_fewer_answers_past_the_window_or_a_short_history_do_not_starve(self):
        s = self.sup()
        self.answers(s, self.WINDOW, past_every=7)  # 3 of 20
        assert s.active() == ()
        s = self.sup()
        self.answers(s, self.WINDOW - 1, past_every=1)  # every one, but the window is not full yet
        assert s.active() == ()

    def test_starved_clears_after_recover_after_with_at_most_the_clear_share_past(self):
        s = self.sup()
        t = self.answers(s, self.WINDOW, past_every=3)  # answers 0, 3, .., 18 past: the median still fast
        assert s.active() == ("starved",)
        t = self.answers(s, 15, t0=t)  # the window of the next answer, 16-35, holds one past: the clear share
        good_since = t
        while t < good_since + self.RECOVER_AFTER - self.DT / 2:
            assert s.active() == ("starved",)  # healthy, but not yet for recover_after
            t = self.answers(s, 1, t0=t)
        self.answers(s, 1, t0=t)
        assert s.active() == ()

    def test_latency_clears_after_recover_after_of_fast_answers(self):
        s = self.sup()
        t = 0.0
        for _ in range(self.WINDOW):
            s.answered(t, self.LATCH_WINDOW)
            t += self.DT
        for _ in range(self.WINDOW // 2 + 1 + int(self.RECOVER_AFTER / self.DT) + 1):
            s.answered(t, 1e-4)
            t += self.DT
        assert s.active() == ()

    # --- receive loss ---------------------------------------------------------------------------
    def test_lost_frames_within_the_span_trip_gentle(self):
        s = self.sup()
        s.lost(0.0, 1)
        s.lost(0.5, self.LOSS_TRIP - 1)
        assert s.active() == ("loss",) and s.counts["lost frames"] == self.LOSS_TRIP

    def test_lost_frames_spread_wider_than_the_span_do_not(self):
        s = self.sup()
        for i in range(5):
            s.lost(i * (self.LOSS_SPAN + 0.01) / (self.LOSS_TRIP - 1), 1)
        assert s.active() == ()

    # --- divergence ------------------------------------------------------------------------------
    def test_body_error_outside_the_envelope_falls_back_to_feed_forward(self):
        s = self.sup()
        s.sample(0.0, self.ENVELOPE * 0.99)
        assert s.active() == ()
        s.sample(0.001, -self.ENVELOPE * 1.01)
        assert s.active() == ("envelope",) and s.degrade() is Degrade.FEED_FORWARD

    def test_envelope_clears_after_recover_after_inside_it(self):
        s = self.sup()
        s.sample(0.0, 2 * self.ENVELOPE)
        s.sample(0.1, 0.0)
        s.sample(0.1 + self.RECOVER_AFTER - 0.01, 0.0)
        assert s.active() == ("envelope",)
        s.sample(0.1 + self.RECOVER_AFTER, 0.0)
        assert s.active() == ()

    def test_half_the_commands_of_limited_for_limited_back_the_gain_off(self):
        """At DT = 40 ms, limited_for holds six updates: three limited of them trip, alternating
        with unlimited ones as a loop oscillating against the slew limit does."""
        s = self.sup()
        s.limited(0.0, True)
        s.limited(self.DT, False)
        s.limited(2 * self.DT, True)
        assert s.active() == ()  # two are not LIMITED_AT_LEAST
        s.limited(3 * self.DT, False)
        s.limited(4 * self.DT, True)
        assert s.active() == ("limited",) and s.degrade() is Degrade.GENTLE

    def test_fewer_than_half_limited_does_not_trip(self):
        s = self.sup()
        for i in range(30):  # one in three limited, forever
            s.limited(i * self.DT, i % 3 == 0)
        assert s.active() == ()

    def test_limits_older_than_limited_for_do_not_count(self):
        s = self.sup()
        s.limited(0.0, True)
        s.limited(self.DT, True)
        s.limited(self.LIMITED_FOR + 0.001, True)  # the first is out of the span: two within it
        assert s.active() == ()
        assert supervisor.LIMITED_AT_LEAST == 3

    # --- the degraded modes ----------------------------------------------------------------------
    def test_the_strongest_degraded_mode_wins(self):
        s = self.sup()
        self.updates(s, self.WINDOW, missed_every=2)
        s.sample(1.0, 1.0)
        assert set(s.active()) == {"timing", "envelope"} and s.degrade() is Degrade.FEED_FORWARD

    def test_under_a_stronger_mode_the_law_is_still_the_held_input_one_while_timing_holds(self):
        s = self.sup()
        for k in range(self.WINDOW):
            s.answered(k * self.DT, 0.9 * self.LATCH_WINDOW)
        assert s.active() == ("latency",) and not s.plans_for_misses()  # late, nothing missed: the own law
        self.updates(s, self.WINDOW, missed_every=2, t0=1.0)
        assert s.degrade() is Degrade.GENTLE and s.plans_for_misses()
        off = Supervisor(SupervisorSettings(enabled=False))
        self.updates(off, self.WINDOW, missed_every=1)
        assert off.active() == ("timing", "held") and not off.plans_for_misses()

    def test_gentle_keeps_gentle_gain_of_the_feedback(self):
        assert supervisor.blend(Degrade.GENTLE, 10.0, 2.0, self.SETTINGS) == pytest.approx(2.0 + self.GENTLE_GAIN * 8)
        assert supervisor.blend(Degrade.FEED_FORWARD, 10.0, 2.0, self.SETTINGS) == 2.0
        assert supervisor.blend(Degrade.NONE, 10.0, 2.0, self.SETTINGS) == 10.0

    @pytest.mark.parametrize("degrade", [Degrade.EXPECTED_HOLD, Degrade.GENTLE])
    def test_the_modes_that_keep_feedback_keep_it_within_authority_of_the_demand(self, degrade):
        s = self.sup()
        far, near = 2.0 + 3 * self.AUTHORITY, 2.0 - 0.5 * self.AUTHORITY
        allowed = [s.allow(degrade, far, 2.0), s.allow(degrade, -far, 2.0), s.allow(degrade, near, 2.0)]
        assert [u for u, _ in allowed] == [pytest.approx(2.0 + self.AUTHORITY), pytest.approx(2.0 - self.AUTHORITY),
                                           supervisor.blend(degrade, near, 2.0, self.SETTINGS)]
        assert [c for _, c in allowed] == [True, True, False]
        assert s.counts["capped"] == 0  # an answer is not yet a command: counted when it is settled
        for i, (_, c) in enumerate(allowed):
            s.limited(i * self.DT, False, c)
        assert s.counts["capped"] == 2

    def test_the_full_law_and_feed_forward_are_not_capped(self):
        s = self.sup()
        assert s.allow(Degrade.NONE, 100.0, 2.0) == (100.0, False)  # the safety layer's clamp and slew act on it
        assert s.allow(Degrade.FEED_FORWARD, 100.0, 2.0) == (2.0, False)

    def test_disabled_it_counts_and_judges_but_never_degrades(self):
        s = Supervisor(SupervisorSettings(enabled=False))
        self.updates(s, self.WINDOW, missed_every=1)
        assert s.active() == ("timing", "held") and s.degrade() is Degrade.NONE

    def test_a_carried_supervisor_keeps_its_evidence_under_new_thresholds(self):
        s = self.sup()
        self.updates(s, self.WINDOW, missed_every=2)
        twin = Supervisor(SupervisorSettings(miss_trip=0.6, window=10))
        twin.carry(s)
        assert twin.active() == ("timing",) and len(twin.outcomes) == 10 and twin.counts["missed"] == 10


# --- judging when the evidence changes ---------------------------------------------------------
class EagerSupervisor(Supervisor):
    """The reference: every rule judged at every call, on every input."""

    def _judge(self, t, changed):
        s = self.s
        bad = {"timing": supervisor.timing_bad(self.outcomes, s), "latency": supervisor.latency_bad(self.latencies, s),
               "loss": supervisor.loss_bad(self.losses, t, s), "envelope": supervisor.envelope_bad(self.body_error, s),
               "limited": supervisor.limited_bad(self.limits, t, s), "starved": supervisor.starved_bad(self.latencies, s),
               "held": self.held_miss}
        good = {"timing": supervisor.timing_good(self.outcomes, s), "starved": supervisor.starved_good(self.latencies, s),
                "held": supervisor.held_good(self.latched_in_a_row, s)}
        for name, rule in self.rules.items():
            after = 0.0 if supervisor.RULE[name].clears_at_once else s.recover_after
            if rule.update(t, bad[name], good.get(name, not bad[name]), after):
                self.trips[name] += 1


# thresholds a few calls can cross both ways, and a second set for a reload to carry over to
QUICK = SupervisorSettings(window=4, miss_trip=0.5, miss_clear=0.25, loss_trip=2, loss_span=0.05, envelope=0.02,
                           limited_for=0.05, recover_after=0.03, held_trip=0.02, held_clear=2)
QUICK_RELOADED = SupervisorSettings(window=3, miss_trip=0.3, miss_clear=0.0, loss_trip=1, loss_span=0.08,
                                    envelope=0.03, limited_for=0.04, recover_after=0.0, held_trip=0.03, held_clear=1)
# (input, step to its instant, value): the instants mostly go forward, and sometimes back a
# little, as the controller's do (an update is judged at its latch instant, ahead of the samples)
EVIDENCE = st.lists(st.tuples(
    st.sampled_from(["outcome", "late", "answered", "lost", "sample", "limited", "reload"]),
    st.floats(-0.004, 0.012), st.floats(0.0, 1.0)), max_size=150)


@settings(max_examples=300, deadline=None)
@given(EVIDENCE)
def test_judging_a_rule_when_its_evidence_changes_decides_as_judging_all_at_every_call(calls):
    lazy, eager = Supervisor(QUICK), EagerSupervisor(QUICK)
    t = 0.0
    for kind, step, value in calls:
        t += step
        for s in (lazy, eager):
            if kind == "outcome":
                s.outcome(t, missed=value < 0.5)
            elif kind == "late":
                s.outcome(t, missed=False, late=True)
            elif kind == "answered":
                s.answered(t, 2 * value * s.s.latch_window)
            elif kind == "lost":
                s.lost(t, int(3 * value))
            elif kind == "sample":
                s.sample(t, 0.06 * (value - 0.5))
            elif kind == "limited":
                s.limited(t, value < 0.6)
        if kind == "reload":
            thresholds = QUICK_RELOADED if lazy.s == QUICK else QUICK
            lazy_next, eager_next = Supervisor(thresholds), EagerSupervisor(thresholds)
            lazy_next.carry(lazy)
            eager_next.carry(eager)
            lazy, eager = lazy_next, eager_next
        assert [(r.active, r.good_since) for r in lazy.rules.values()] == \
               [(r.active, r.good_since) for r in eager.rules.values()]
        assert lazy.trips == eager.trips and lazy.degrade() is eager.degrade()
        assert lazy.plans_for_misses() == eager.plans_for_misses()
