"""The supervisor: it watches whether the timing contract and the loop hold, and backs the
law off when they do not.

Every result of the scheme assumes that each command reaches the actuator inside its latch
window; a loop that keeps its full gain on a wrong picture of the applied force can do far
worse than open loop. So each rule (RULES, the one table of them) is a plain function of the
evidence handed in, leads to a defined degraded mode, sets its fault bit, and clears with
hysteresis. Why each rule and mode is what it is, with the runs that decided it: docs/control.md,
§10.1 "Supervisor". Nothing here reads a clock: every call carries its instant.
"""
from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass
from enum import IntEnum
from typing import Callable

from .safety import Fault


class Degrade(IntEnum):
    """The degraded modes, weakest first: with several rules active the strongest applies."""

    NONE = 0
    # the held-input state feedback on the filter's estimate (timing_aware's law, whatever the
    # strategy), its gain planned for the recent share of missed updates
    EXPECTED_HOLD = 1
    GENTLE = 2  # u = F + gentle_gain (u_law - F)
    FEED_FORWARD = 3  # u = F: what open loop does


@dataclass(frozen=True)
class SupervisorSettings:
    enabled: bool = True
    window: int = 20  # updates (and answers) the timing, latency and starved rules look back over
    # share of missed updates in the window that trips the timing rule, and of the service's own
    # answers past the latch window that trips the starved rule
    miss_trip: float = 0.2
    miss_clear: float = 0.05  # ... and the share at or below which each may clear
    latency_trip: float = 0.8  # median answer latency, as a fraction of the latch window, that trips
    loss_trip: int = 3  # frames lost within loss_span that trip the receive-loss rule
    loss_span: float = 1.0  # s
    # m of |X_B - r| beyond which the loop has diverged: over 3x the largest error of a fault-free
    # run (tests/test_actuator.py), and above open loop's whose tip-in updates were missed
    envelope: float = 0.025
    limited_for: float = 0.2  # s over which the share of limited commands is judged
    recover_after: float = 1.0  # s of healthy evidence before a rule clears
    gentle_gain: float = 0.5  # the share of the law's feedback kept in the gentle mode
    held_trip: float = 0.19  # s since the last latch at which a missed update trips the held rule
    held_clear: int = 2  # updates latched in a row that clear it
    # N: in the expected-hold and gentle modes the feedback moves the force at most this far
    # from the demand (fault-free, none and six_rule ask for up to 4.2 N, timing_aware 7.6 N)
    authority: float = 6.0
    # the actuator's latch window (s), judged against; not a field of [supervisor]: it is
    # [actuator] latch_window, the contract the rig and the engine ECU keep
    latch_window: float = 0.005


# --- the rules: one plain function each ----------------------------------------------------
def timing_bad(outcomes: deque, s: SupervisorSettings) -> bool:
    """Too many of the recent updates were missed: the force was held through them."""
    return len(outcomes) >= s.window and sum(outcomes) / len(outcomes) >= s.miss_trip


def timing_good(outcomes: deque, s: SupervisorSettings) -> bool:
    return not outcomes or sum(outcomes) / len(outcomes) <= s.miss_clear


def latency_bad(latencies: deque, s: SupervisorSettings) -> bool:
    """The service itself answers too close to the end of the latch window, typically (the
    median; of an even count, the upper one)."""
    return len(latencies) >= s.window and sorted(latencies)[len(latencies) // 2] > s.latency_trip * s.latch_window


def _share_past_window(latencies: deque, s: SupervisorSettings) -> float:
    return sum(lat > s.latch_window for lat in latencies) / len(latencies) if latencies else 0.0


def starved_bad(latencies: deque, s: SupervisorSettings) -> bool:
    """The service misses its own updates: at least `miss_trip` of its recent answers went out
    after the latch window closed, whatever the actuator reports (the timing rule's evidence)."""
    return len(latencies) >= s.window and _share_past_window(latencies, s) >= s.miss_trip


def starved_good(latencies: deque, s: SupervisorSettings) -> bool:
    return _share_past_window(latencies, s) <= s.miss_clear


def loss_bad(losses: deque, t: float, s: SupervisorSettings) -> bool:
    """Frames the controller should have had were lost: its picture of the plant has holes."""
    return sum(n for ts, n in losses if t - ts <= s.loss_span) >= s.loss_trip


def envelope_bad(body_error: float, s: SupervisorSettings) -> bool:
    return abs(body_error) > s.envelope


LIMITED_AT_LEAST = 3  # limited commands within limited_for before the limit rule may trip


def limited_bad(limits: deque, t: float, s: SupervisorSettings) -> bool:
    """The loop keeps asking for more than the actuator may give: at least half of the recent
    commands were changed by the clamp or the slew limit. A loop that has started to oscillate
    against the slew limit alternates limited and unlimited commands, so an unbroken run of
    limited ones came too late (case 6 seed 4 of the tuned timing_aware: first limited command
    at 2.16 s, 9 of the next 12 limited, the envelope crossed at 2.64 s)."""
    recent = [limited for ts, limited in limits if t - ts <= s.limited_for]
    n = sum(recent)
    return n >= LIMITED_AT_LEAST and 2 * n >= len(recent)


def held_bad(missed: bool, since_latch: float, s: SupervisorSettings) -> bool:
    """The actuator has held one force for `held_trip` and goes on holding it."""
    return missed and since_latch >= s.held_trip


def held_good(latched_in_a_row: int, s: SupervisorSettings) -> bool:
    return latched_in_a_row >= s.held_clear


# How fast the long-run miss rate follows the outcomes, per update: a memory of about 50
# updates (2 s at the rig's intervals), longer than the window and than the usual gap between
# two bursts of misses (sim/actuator.py: a burst starts at 5 % of the updates)
MISS_RATE_GAIN = 0.02



@dataclass(frozen=True)
class Rule:
    """One rule, whole: the one place a rule is named, with its degraded mode, its fault bit in
    ControllerStatus, its evidence and its verdict. Its bit in SupervisorStatus.Rules is its
    place in RULES (`rule_bits`); docs/control.md's table of the rules and docs/bus.md's Rules
    bits are checked against RULES (tests/test_supervisor.py)."""

    name: str
    degrade: Degrade  # the mode the law degrades to while the rule holds
    fault: Fault  # its bit in ControllerStatus.Faults
    evidence: str  # the Supervisor call whose evidence it is judged on
    verdict: Callable[["Supervisor", float], tuple[bool, bool]]  # (bad, good) on the evidence at t
    clears_at_once: bool = False  # as soon as its good evidence holds, not after recover_after
    # its evidence can age out, so the instant alone can change its verdict while this holds
    ageing: Callable[["Supervisor"], bool] | None = None


def _bad_or_good(bad: Callable[["Supervisor", float], bool]) -> Callable[["Supervisor", float], tuple[bool, bool]]:
    """The verdict of a rule whose good evidence is the absence of its bad."""
    def verdict(sup: "Supervisor", t: float) -> tuple[bool, bool]:
        b = bad(sup, t)
        return b, not b
    return verdict


RULES: tuple[Rule, ...] = (
    Rule("timing", Degrade.EXPECTED_HOLD, Fault.TIMING, "outcome",
         lambda sup, t: (timing_bad(sup.outcomes, sup.s), timing_good(sup.outcomes, sup.s))),
    Rule("latency", Degrade.GENTLE, Fault.TIMING, "answered",
         _bad_or_good(lambda sup, t: latency_bad(sup.latencies, sup.s))),
    Rule("loss", Degrade.GENTLE, Fault.TIMING, "lost", _bad_or_good(lambda sup, t: loss_bad(sup.losses, t, sup.s)),
         ageing=lambda sup: bool(sup.losses)),
    Rule("envelope", Degrade.FEED_FORWARD, Fault.DIVERGED, "sample",
         _bad_or_good(lambda sup, t: envelope_bad(sup.body_error, sup.s))),
    Rule("limited", Degrade.GENTLE, Fault.DIVERGED, "limited",
         _bad_or_good(lambda sup, t: limited_bad(sup.limits, t, sup.s)),
         ageing=lambda sup: sum(limited for _, limited in sup.limits) >= LIMITED_AT_LEAST),
    Rule("starved", Degrade.FEED_FORWARD, Fault.TIMING, "answered",
         lambda sup, t: (starved_bad(sup.latencies, sup.s), starved_good(sup.latencies, sup.s))),
    Rule("held", Degrade.FEED_FORWARD, Fault.TIMING, "outcome",
         lambda sup, t: (sup.held_miss, held_good(sup.latched_in_a_row, sup.s)), clears_at_once=True),
)
RULE = {r.name: r for r in RULES}
# the rules each call's evidence is for
JUDGED_ON = {ev: tuple(r.name for r in RULES if r.evidence == ev) for ev in dict.fromkeys(r.evidence for r in RULES)}
AGEING = tuple(r for r in RULES if r.ageing is not None)
SAMPLE_VERDICTS = tuple((name, RULE[name].verdict) for name in JUDGED_ON["sample"])  # judged at every sample


def rule_bits(active: tuple[str, ...]) -> int:
    """SupervisorStatus.Rules: bit i for the i-th rule of RULES that holds."""
    return sum(1 << i for i, r in enumerate(RULES) if r.name in active)


def faults(active: tuple[str, ...]) -> Fault:
    """The ControllerStatus fault bits of the rules that hold."""
    f = Fault.NONE
    for name in active:
        f |= RULE[name].fault
    return f


class Hysteresis:
    """Active from the first bad evidence until the evidence has been good for `recover_after`."""

    def __init__(self) -> None:
        self.active = False
        self.good_since: float | None = None

    def update(self, t: float, bad: bool, good: bool, recover_after: float) -> bool:
        """True when it has just tripped."""
        if bad:
            tripped = not self.active
            self.active, self.good_since = True, None
            return tripped
        if self.active:
            if not good:
                self.good_since = None
                return False
            if self.good_since is None:
                self.good_since = t
            if t - self.good_since >= recover_after:  # at once, for recover_after 0
                self.active, self.good_since = False, None
        return False


def blend(degrade: Degrade, u_law: float, u_ff: float, s: SupervisorSettings) -> float:
    """The command the degraded mode allows, from the law's and the feed-forward's."""
    if degrade is Degrade.FEED_FORWARD:
        return u_ff
    if degrade is Degrade.GENTLE:
        return u_ff + s.gentle_gain * (u_law - u_ff)
    return u_law


def capped(degrade: Degrade, u: float, u_ff: float, s: SupervisorSettings) -> float:
    """The command of a mode that keeps some feedback, within `authority` of the demand."""
    if degrade in (Degrade.EXPECTED_HOLD, Degrade.GENTLE):
        return min(max(u, u_ff - s.authority), u_ff + s.authority)
    return u


class Supervisor:
    """The evidence, the rules' states and the counts. Fed by the controller at each update,
    answer, actuator report and encoder sample."""

    def __init__(self, s: SupervisorSettings):
        self.s = s
        self.outcomes: deque[int] = deque(maxlen=s.window)  # 1: missed, per update
        self.miss_rate = 0.0  # the long-run share of missed updates (MISS_RATE_GAIN)
        self.latencies: deque[float] = deque(maxlen=s.window)
        self.losses: deque[tuple[float, int]] = deque()
        self.body_error = 0.0
        self.limits: deque[tuple[float, bool]] = deque()  # (instant, limited) of the recent commands
        self.last_latch: float | None = None  # instant of the last update the actuator latched
        self.held_miss = False  # the last update was missed held_trip or more after that latch
        self.latched_in_a_row = 0
        self.rules = {r.name: Hysteresis() for r in RULES}
        # the verdict (bad, good) each rule was last handed; None: not judged yet
        self._judged: dict[str, tuple[bool, bool] | None] = dict.fromkeys(RULE)
        # some rule must be judged at the next call whatever the evidence (_judge)
        self._watch = True
        self.trips: Counter[str] = Counter()  # rule -> times it tripped
        self.counts: Counter[str] = Counter()  # missed, late, lost frames, answers judged late

    def copy(self) -> "Supervisor":
        twin = Supervisor(self.s)
        twin.carry(self)
        return twin

    def carry(self, old: "Supervisor") -> None:
        """Go on from `old`'s evidence, rule states and counts, under this one's thresholds."""
        self.outcomes.extend(old.outcomes)
        self.miss_rate = old.miss_rate
        self.latencies.extend(old.latencies)
        self.losses.extend(old.losses)
        self.body_error = old.body_error
        self.limits.extend(old.limits)
        self.last_latch, self.held_miss, self.latched_in_a_row = old.last_latch, old.held_miss, old.latched_in_a_row
        for name, rule in old.rules.items():
            self.rules[name].active, self.rules[name].good_since = rule.active, rule.good_since
        self.trips, self.counts = Counter(old.trips), Counter(old.counts)
        self._judged, self._watch = dict.fromkeys(RULE), True  # under these thresholds

    # --- evidence -----------------------------------------------------------------------
    def outcome(self, t: float, missed: bool, late: bool = False) -> None:
        """What became of one update: missed (the force was held), or latched late."""
        self.counts["missed"] += missed
        self.counts["late"] += late and not missed
        self.outcomes.append(int(missed))
        self.miss_rate += MISS_RATE_GAIN * (int(missed) - self.miss_rate)
        if self.last_latch is None:  # the force before the first report: from the first one on
            self.last_latch = t
        self.held_miss = held_bad(missed, t - self.last_latch, self.s)
        self.latched_in_a_row = 0 if missed else self.latched_in_a_row + 1
        if not missed:
            self.last_latch = t
        self._judge(t, JUDGED_ON["outcome"])

    def answered(self, t: float, latency: float) -> None:
        self.latencies.append(latency)
        self._judge(t, JUDGED_ON["answered"])

    def lost(self, t: float, frames: int) -> None:
        if frames > 0:
            self.counts["lost frames"] += frames
            self.losses.append((t, frames))
        while self.losses and t - self.losses[0][0] > self.s.loss_span:
            self.losses.popleft()
        self._judge(t, JUDGED_ON["lost"])

    def sample(self, t: float, body_error: float) -> None:
        self.body_error = body_error
        # a sample's evidence ages nothing: unless a rule is watched, its verdicts decide alone
        # (a loop, not any() over a generator: this runs at every sample of every run)
        if self._watch:
            self._judge(t, JUDGED_ON["sample"])
            return
        judged = self._judged
        for name, verdict in SAMPLE_VERDICTS:
            if judged[name] != verdict(self, t):
                self._judge(t, JUDGED_ON["sample"])
                return

    def limited(self, t: float, limited: bool, capped: bool = False) -> None:
        """A command settled: whether the safety limits changed it, and the degraded mode's cap."""
        self.counts["capped"] += capped
        self.limits.append((t, limited))
        while t - self.limits[0][0] > self.s.limited_for:
            self.limits.popleft()
        self._judge(t, JUDGED_ON["limited"])

    # --- decisions ----------------------------------------------------------------------
    def _judge(self, t: float, changed: tuple[str, ...]) -> None:
        """Hand each rule its verdict at t, as if every rule were judged at every call.

        A rule's verdict changes only with its own evidence (`changed` names the rules whose
        evidence this call changed) or, for loss and limited, with the instant, while they have
        evidence that can age out. Handing a rule the verdict it had last time changes nothing,
        unless it is active and waiting out recover_after, so those calls are left out: judging
        every rule at every encoder sample cost 28 % of a closed-loop run, for an envelope
        verdict that changes a few times a run (tests/test_supervisor.py holds the two ways to
        the same decisions)."""
        timed = tuple(r.name for r in AGEING if r.ageing(self))
        watch = bool(timed)
        for name, state in self.rules.items():
            rule, last = RULE[name], self._judged[name]
            verdict = rule.verdict(self, t) if last is None or name in changed or name in timed else last
            if verdict != last or (state.active and state.good_since is not None):
                self._judged[name] = verdict
                bad, good = verdict
                if state.update(t, bad, good, 0.0 if rule.clears_at_once else self.s.recover_after):
                    self.trips[name] += 1
            watch = watch or (state.active and state.good_since is not None)
        self._watch = watch

    def allow(self, degrade: Degrade, u_law: float, u_ff: float) -> tuple[float, bool]:
        """The command the degraded mode allows (blend, then capped), and whether the cap changed
        it: counted when the command is settled (`limited`), so that an answer changes nothing."""
        u = blend(degrade, u_law, u_ff, self.s)
        allowed = capped(degrade, u, u_ff, self.s)
        return allowed, allowed != u

    def miss_share(self) -> float:
        """The share of missed updates the held-input law plans its gain for, supervised or
        not: that of the last `window` updates, or the long-run rate where it is more. Misses
        come in bursts, and between two the window empties while the next is as likely as
        ever; planning for the window alone, the stiff tuned timing_aware met each burst with
        its full gain (cases 3 and 7: 0.100 under bursts against 0.070 with the rate)."""
        recent = sum(self.outcomes) / len(self.outcomes) if self.outcomes else 0.0
        return max(recent, self.miss_rate)

    def active(self) -> tuple[str, ...]:
        return tuple(name for name, rule in self.rules.items() if rule.active)

    def plans_for_misses(self) -> bool:
        """Whether the law is to be the held-input one: the timing rule holds, whichever mode
        applies on top of it."""
        return self.s.enabled and self.rules["timing"].active

    def degrade(self) -> Degrade:
        if not self.s.enabled:
            return Degrade.NONE
        return max((RULE[name].degrade for name in self.active()), default=Degrade.NONE)
