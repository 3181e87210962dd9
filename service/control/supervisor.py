"""The supervisor: it watches whether the timing contract and the loop hold, and backs the
law off when they do not (docs/control.md, "Supervisor").

Every result of the scheme assumes that each command reaches the actuator inside its latch
window. When that stops being true (a busy machine answers late, a bus drops frames) a loop
that keeps its full gain on a wrong picture of the applied force can do far worse than open
loop. So each rule below is one plain function of the evidence handed in; each leads to a
defined degraded mode, sets its own fault bit, and clears with hysteresis once the evidence
has been healthy for `recover_after`:

- timing: the share of missed updates over the last `window` updates -> expected hold (a late
  latch inside the window is within the contract: it is counted, and the latency rule watches
  the service's own share of the lateness);
- latency: the median answer latency over the last `window` answers against the latch window -> gentle;
- starved: the share of the last `window` answers that the service itself sent past the latch
  window -> feed-forward;
- receive loss: frames lost (alive-counter gaps, kernel drops) within `loss_span` -> gentle;
- envelope: the body error |X_B - r| outside `envelope` -> feed-forward;
- limited: at least half the commands of the last `limited_for` changed by the clamp or the
  slew limit (and at least LIMITED_AT_LEAST of them) -> gentle;
- held: an update missed `held_trip` after the last latch (the force has been held that long)
  -> feed-forward, until `held_clear` updates in a row have latched again.

Missed updates that the controller knows of (reported by the actuator, or inferred from its
own late answers) do not falsify the switched Kalman filter: the applied forces it integrates
are corrected (latches.py). They do falsify the SDC's own observer, which assumes that each of
its commands was applied; after a burst of misses at a tip-in it has wound up, and the next
latched command overshoots. So the timing rule's mode is the held-input state feedback on the
filter's estimate (timing_aware's law, the same H2 derivation), whose gain plans for the holds a
command can expect when the recent share of the updates is missed (timing_aware.HoldGainTable).
A gentler gain was tried for this rule during development and did worse (docs/control.md,
"Supervisor").
Gentle, for the rules whose evidence says the picture itself may be wrong (the service's own
lateness, lost frames) or that the gain is too much for the actuator (commands limited),
blends the law's command towards the feed-forward, u = F + gentle_gain (u_law - F): less
gain, so a wrong estimate is amplified less and a loop oscillating against the slew limit
gets out of it. Feed-forward is the demand alone, what open loop does, for a loop whose error
has left the envelope.
A service starved of its CPU (it shares it with other work at the default priority) misses its
own updates, and the commands that do land are held for several intervals while the body
swings on: a feedback command held through half a shuffle period pumps it, where a held demand
is harmless. In rounds of 4 busy loops beside it, six_rule scored up to 10x open loop's run of
the same round with 57 of 151 updates missed (bench/busy_load.py), after the timing and
latency rules had backed it off to the gentle held-input law. So a service that misses its
own window gives the feedback up until it keeps time again.
The modes are a scale, the strongest active one applies, with one exception: while the timing
rule holds, the law that a gentle blend backs off is still the held-input law. A starved
service misses its own updates and answers late, so the timing and latency rules trip
together; the gentle blend of the strategy's own law then brought back the wound-up SDC
observer in the middle of the misses (4 busy loops, six_rule 0.79 against open loop's 0.51
in the same round, in a scratch loop over demo.run_over_bus as bench/busy_load.py calls it).
The held rule is there for the tail that the means hide. Under bursts of misses, one run in a
few hundred had two bursts straddle the tip-in with a single latch between them: the feedback
command of that latch was held until the actuator let go, 200 ms later, and the run ended at
4-8x open loop's run of the same seed (ptdamp study --first-seed 100 --seeds 20, case 3 seed 100
and case 4 seed 109). A held demand is harmless where a held feedback command is not, and an
actuator that has just held one force for several intervals is likely to do so again; so once
it has, the commands are the demand alone until it latches on consecutive updates again. It
trips just before the actuator lets go (command_timeout, 0.2 s): at 0.15 s it tripped on four
misses in a row, which 30 % random misses give about once a run, and cost 5-8 % of the mean on
the runs of bench/hold_rules.py for the same cut of the tail under bursts. It clears on
latches, not after recover_after: a time-based clearing kept the feedback off for a second
after every run of misses and cost 13-19 % of the mean.
Both modes that keep some feedback (expected hold, gentle) bound it: the force is at most
`authority` from the demand. Fault-free, none and six_rule never ask for more than 4.2 N beyond
the demand, timing_aware for up to 7.6 N (bench/authority.py: seeds 100-119, every case, nominal
plant), and a fault-free run never enters these modes; under dense misses the held-input law asked
for 12-14 N, and such a command held two to four intervals pumped the shuffle (case 7 seed 108
under `miss30`: 16 of 26 updates missed, never more than three in a row and so never tripping
the held rule, ended at 1.8-2.2x open loop's run of the same seed). At 6 N it took that run to
0.84x and cost nothing of the mean (bench/hold_rules.py, 4 and 8 N beside it); feed-forward once
half the window was missed made it worse (2.9-3.2x): by then the shuffle is excited.
Nothing here reads a clock: every call carries its instant.
"""
from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass
from enum import IntEnum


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

RULE_MODES = {"timing": Degrade.EXPECTED_HOLD, "latency": Degrade.GENTLE, "loss": Degrade.GENTLE,
              "envelope": Degrade.FEED_FORWARD, "limited": Degrade.GENTLE, "starved": Degrade.FEED_FORWARD,
              "held": Degrade.FEED_FORWARD}
# the rules that clear as soon as their good evidence holds, not after recover_after of it
CLEAR_AT_ONCE = frozenset({"held"})
ENVELOPE = ("envelope",)  # the rules an encoder sample's evidence is for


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
        self.rules = {name: Hysteresis() for name in RULE_MODES}
        # the verdict (bad, good) each rule was last handed; None: not judged yet
        self._judged: dict[str, tuple[bool, bool] | None] = dict.fromkeys(RULE_MODES)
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
        self._judged, self._watch = dict.fromkeys(RULE_MODES), True  # under these thresholds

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
        self._judge(t, ("timing", "held"))

    def answered(self, t: float, latency: float) -> None:
        self.latencies.append(latency)
        self._judge(t, ("latency", "starved"))

    def lost(self, t: float, frames: int) -> None:
        if frames > 0:
            self.counts["lost frames"] += frames
            self.losses.append((t, frames))
        while self.losses and t - self.losses[0][0] > self.s.loss_span:
            self.losses.popleft()
        self._judge(t, ("loss",))

    def sample(self, t: float, body_error: float) -> None:
        self.body_error = body_error
        self._judge(t, ENVELOPE)

    def limited(self, t: float, limited: bool) -> None:
        self.limits.append((t, limited))
        while t - self.limits[0][0] > self.s.limited_for:
            self.limits.popleft()
        self._judge(t, ("limited",))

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
        if not self._watch and changed is ENVELOPE and self._judged["envelope"] == self._verdict("envelope", t):
            return
        timed = self._timed()
        watch = bool(timed)
        for name, rule in self.rules.items():
            last = self._judged[name]
            verdict = self._verdict(name, t) if last is None or name in changed or name in timed else last
            if verdict != last or (rule.active and rule.good_since is not None):
                self._judged[name] = verdict
                bad, good = verdict
                after = 0.0 if name in CLEAR_AT_ONCE else self.s.recover_after
                if rule.update(t, bad, good, after):
                    self.trips[name] += 1
            watch = watch or (rule.active and rule.good_since is not None)
        self._watch = watch

    def _verdict(self, name: str, t: float) -> tuple[bool, bool]:
        """(bad, good) of one rule on the evidence at t; good is not bad, but for the rules that
        clear on evidence of their own."""
        s = self.s
        if name == "envelope":  # first: the one asked at every encoder sample
            bad = envelope_bad(self.body_error, s)
        elif name == "timing":
            return timing_bad(self.outcomes, s), timing_good(self.outcomes, s)
        elif name == "latency":
            bad = latency_bad(self.latencies, s)
        elif name == "starved":
            return starved_bad(self.latencies, s), starved_good(self.latencies, s)
        elif name == "loss":
            bad = loss_bad(self.losses, t, s)
        elif name == "limited":
            bad = limited_bad(self.limits, t, s)
        else:  # held
            return self.held_miss, held_good(self.latched_in_a_row, s)
        return bad, not bad

    def _timed(self) -> tuple[str, ...]:
        """The rules whose verdict the instant alone can change: loss while frames lost are
        kept, limited while enough limited commands are kept to trip it."""
        timed = ("loss",) if self.losses else ()
        if sum(limited for _, limited in self.limits) >= LIMITED_AT_LEAST:
            timed += ("limited",)
        return timed

    def allow(self, degrade: Degrade, u_law: float, u_ff: float) -> float:
        """The command the degraded mode allows (blend, then capped); commands the cap changed
        are counted."""
        u = blend(degrade, u_law, u_ff, self.s)
        allowed = capped(degrade, u, u_ff, self.s)
        self.counts["capped"] += allowed != u
        return allowed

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
        return max((RULE_MODES[name] for name in self.active()), default=Degrade.NONE)
