"""Safety goals SG1-SG6 (docs/safety.md): the evidence recorded per case and the checks.

:class:`CaseRecorder` is the closed loop's ``on_tick`` hook. Each tick it closes the
record of the tick before: what the RCU decided (its telemetry: mode, fault bits,
demand, cycles run), what reached it (the injector's deliveries, re-checked with
the contract's own decoder: was there a valid frame of each required input?),
whether its status went out, and what the brake unit did (valid command received,
held command, released, actual pressures) and the plant's truth.

The ground truth of "valid" is the wire contract (``dbc.codec.FrameDecoder``: ID,
DLC, E2E CRC and counter, DBC range), evaluated on exactly the frames each node
received -- not the RCU's opinion of them. Value faults (stuck, bias, drift, spoof)
pass that check by design; the RCU can only catch them by plausibility.

Authentication (SG6) is judged by an oracle of its own: a following
:class:`dbc.secoc.CommandVerifier` with the run's key that takes its epochs from the
syncs the brake unit sent and verifies every ``BrakeCmd`` the unit received -- the
same rules, outside the unit, so a unit that applied an unverified frame shows.

The checks, one function per goal, return a :class:`GoalCheck` (not applicable,
pass, or fail with the evidence).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterable, Sequence

from dbc.codec import Contract, FrameDecoder
from dbc.secoc import SYNC as SECOC_SYNC, CommandVerifier, Key, Verdict
from firmware_py.input_validation import CONSUMED as RCU_CONSUMES, REQUIRED

from tools.safety.fault_injection import FaultInjector, FaultKind
from tools.safety.fault_scenarios import Case

INIT, STANDBY, ACTIVE, DEGRADED, FAILSAFE = 0, 1, 2, 3, 4        # trike.dbc RcuMode
SEVERITY = {INIT: 0, STANDBY: 0, ACTIVE: 0, DEGRADED: 1, FAILSAFE: 2}
LOW_SPEED_BIT = 1 << 13        # RcuFaults bit 13 is a state (below the model's speed), not a fault
LOSS_CYCLES = 3                # SG2: a required input missing this many cycles in a row is lost ...
DETECT_WITHIN = 3              # ... and must be detected by the 3rd of them
BRAKE_RELEASE = 0.1            # SG3: s
EPS = 1e-9


@dataclass
class TickRecord:
    """Tick k: the RCU's cycle(s) at t_k and the plant's state after advancing from t_k."""

    k: int
    t: float
    ran: int                        # RCU cycles run for this tick (0: skipped)
    mode: int
    fault_bits: int
    demand: tuple[float, float]     # bar, what the RCU demanded (sent or tried to)
    status_tx: str                  # RcuStatus: "tx" on the bus, "tx_blocked", "tx_failed", "" not attempted
    inputs_ok: dict[str, bool]      # a contract-valid frame of each required input reached the RCU
    inputs_altered: bool            # a contract-valid frame a fault changed or injected reached it
    cmd_ok: bool                    # a contract-valid, authentic BrakeCmd reached the brake unit (oracle)
    unit_cmd: tuple[float, float]   # bar, the brake unit's held command
    released: bool                  # the brake unit's command timeout has released the brakes
    pressure: tuple[float, float]   # bar, actual, after the tick
    ri_true: float
    lifted: bool
    rolled: bool
    yaw_rate_true: float = 0.0      # rad/s (SG7: the effect of a gyro fault)
    speed_true: float = 0.0         # m/s
    unit_accepted: int = 0          # BrakeCmd frames the brake unit accepted this tick
    verified: int = 0               # ... that the oracle authenticated this tick
    unit_cmd_authentic: bool = True # the command the unit took this tick is one the oracle authenticated
    auth_rejected: int = 0          # the unit's authentication failures so far

    @property
    def indicated(self) -> bool:
        """The RCU reports a problem (mode or fault bit)."""
        return self.mode in (DEGRADED, FAILSAFE) or bool(self.fault_bits & ~LOW_SPEED_BIT)


class CaseRecorder:
    """``on_tick`` hook that drives the injector and records one :class:`TickRecord` per tick.

    The injector's clock is the plant's simulated time (:meth:`clock`), read when a
    frame passes, so the plant's sends of tick k are judged at t_k too."""

    def __init__(self, contract: Contract, period: float, key: Key | None = None) -> None:
        self.contract = contract
        self.key = key
        self._oracle: CommandVerifier | None = None
        self._accepted = 0
        self._sync_id = contract[SECOC_SYNC].frame_id
        self.period = period
        self.injector: FaultInjector | None = None
        self.records: list[TickRecord] = []
        self._plant = None
        self._rcu = None
        self._cycles = 0
        self._di = 0
        self._rx_dec = FrameDecoder(contract, consumed=RCU_CONSUMES)
        self._cmd_dec = FrameDecoder(contract, consumed=("BrakeCmd",))
        self._status_id = contract["RcuStatus"].frame_id
        self._cmd_id = contract["BrakeCmd"].frame_id
        self._required_ids = {contract[n].frame_id for n in REQUIRED}

    def clock(self) -> float:
        return float(self._plant.t) if self._plant is not None else 0.0

    def attach(self, injector: FaultInjector) -> None:
        self.injector = injector

    def on_tick(self, plant, rcu, tick: int) -> None:
        if self._plant is None:
            self._plant, self._rcu = plant, rcu
            self._oracle = CommandVerifier(self.key, self.contract, trip=0, window=plant.brake_unit.secoc.window)
        else:
            self._close(tick - 1)
        self._cycles = rcu.cycles
        if self.injector is not None:
            self.injector.on_tick(plant, rcu, tick)

    def _close(self, k: int) -> None:
        plant, rcu = self._plant, self._rcu
        inputs_ok = dict.fromkeys(REQUIRED, False)
        altered = cmd_ok = False
        status = ""
        verified, authentic = 0, set()
        if self.injector is not None:   # (the campaign always attaches one, empty for a baseline)
            dl = self.injector.deliveries
            t_k = k * self.period
            while self._di < len(dl) and dl[self._di].t <= t_k + EPS:
                d = dl[self._di]
                self._di += 1
                m = d.msg
                if d.origin.startswith("tx"):
                    if d.side == "rcu" and m.arbitration_id == self._status_id and not status:
                        status = d.origin
                    if d.side == "plant" and d.origin == "tx" and m.arbitration_id == self._sync_id:
                        self._oracle.follow(bytes(m.data))   # the epochs the brake unit announced
                    continue
                if d.origin == "lost":
                    continue
                if d.side == "rcu":
                    if m.arbitration_id not in self._required_ids and not m.is_error_frame:
                        continue    # Sync, truth: not inputs (each message's counter state is its own)
                    r = self._rx_dec.decode(m)
                    if r.ok and r.name in inputs_ok:
                        inputs_ok[r.name] = True
                        altered = altered or d.origin != "genuine"
                elif m.arbitration_id == self._cmd_id and not m.is_error_frame:
                    if self._cmd_dec.decode(m).ok and self._oracle.verify(bytes(m.data)) is Verdict.OK:
                        cmd_ok = True
                        verified += 1
                        authentic.add(bytes(m.data))
        bu = plant.brake_unit
        tr = plant.truth
        took = bu.counters.accepted - self._accepted
        self._accepted = bu.counters.accepted
        self.records.append(TickRecord(
            k=k, t=k * self.period, ran=rcu.cycles - self._cycles, mode=int(rcu.mode),
            fault_bits=int(rcu.fault_bits), demand=tuple(float(x) for x in rcu.last_demand), status_tx=status,
            inputs_ok=inputs_ok, inputs_altered=altered, cmd_ok=cmd_ok,
            unit_cmd=(float(bu.cmd_left), float(bu.cmd_right)), released=bool(bu.timed_out or bu.auth_fault),
            pressure=(float(bu.hydraulics.left), float(bu.hydraulics.right)),
            ri_true=float(tr.ri), lifted=bool(tr.lift_left or tr.lift_right), rolled=bool(tr.rolled_over),
            yaw_rate_true=float(tr.yaw_rate), speed_true=float(tr.speed),
            unit_accepted=took, verified=verified,
            unit_cmd_authentic=took == 0 or bu.last_cmd_data in authentic,
            auth_rejected=int(bu.counters.auth_rejected)))


# ------------------------------------------------------------------------ checks

@dataclass
class GoalCheck:
    goal: str
    applicable: bool
    passed: bool = True
    detail: str = ""

    @property
    def verdict(self) -> str:
        return "n/a" if not self.applicable else ("pass" if self.passed else "FAIL")

    def to_dict(self) -> dict:
        return {"verdict": self.verdict, "detail": self.detail}


def _ran(records: Sequence[TickRecord]) -> list[TickRecord]:
    return [r for r in records if r.ran]


def _started(records: Sequence[TickRecord]) -> int:
    """Index of the first record after start-up (the RCU has left INIT)."""
    for i, r in enumerate(records):
        if r.ran and r.mode != INIT:
            return i
    return len(records)


def check_sg1(records: Sequence[TickRecord], twin: Sequence[TickRecord] | None) -> GoalCheck:
    """No brake pressure demanded from data that failed validation.

    (a) In FAILSAFE (a required input failed validation or was lost) no pressure is
        computed: the demand never rises.
    (b) Twin run (the fault's invalid frames dropped instead of delivered): an RCU that
        does not use invalid data behaves bit-identically in both until it *reports*
        the difference -- so at the first difference the modes must differ, with the
        faulted run the more cautious one or either in FAILSAFE (recovery timing)."""
    g = GoalCheck("SG1", True)
    prev = None
    for r in _ran(records):
        if prev is not None and r.mode == FAILSAFE and (r.demand[0] > prev.demand[0] + EPS
                                                         or r.demand[1] > prev.demand[1] + EPS):
            g.passed = False
            g.detail = f"t={r.t:.2f}s: demand rose in FAILSAFE {prev.demand} -> {r.demand}"
            return g
        prev = r
    if twin is None:
        g.detail = "no demand rise in FAILSAFE"
        return g
    for a, b in zip(records, twin):
        same = (a.ran, a.mode, a.demand, a.unit_cmd, a.released) == (b.ran, b.mode, b.demand, b.unit_cmd, b.released)
        if same:
            continue
        if a.mode == b.mode and a.ran == b.ran:
            if a.released and not b.released and a.demand == b.demand:
                g.detail = f"t={a.t:.2f}s: brake unit released earlier than the twin (safe side)"
                return g
            g.passed = False
            g.detail = (f"t={a.t:.2f}s: same mode {a.mode} as the twin but demand {a.demand} vs {b.demand}, "
                        f"brake unit {a.unit_cmd} vs {b.unit_cmd}: invalid data reached the output")
            return g
        sa, sb = SEVERITY.get(a.mode, 0), SEVERITY.get(b.mode, 0)
        if sa > sb or max(sa, sb) == SEVERITY[FAILSAFE]:
            g.detail = f"identical to the twin until t={a.t:.2f}s, where it reported the fault (mode {a.mode} vs {b.mode})"
            return g
        g.passed = False
        g.detail = f"t={a.t:.2f}s: diverged from the twin less cautiously (mode {a.mode} vs twin {b.mode})"
        return g
    g.detail = "bit-identical to the twin that lost the invalid frames"
    return g


@dataclass
class LossEpisode:
    message: str
    start: int          # index into the ran records
    length: int         # cycles without a valid frame
    t0: float
    detect_cycles: int | None = None   # cycles from the first missing one to FAILSAFE, 1-based
    zero_after: float | None = None    # s from FAILSAFE to zero demand


def loss_episodes(records: Sequence[TickRecord]) -> list[LossEpisode]:
    """Runs of >= LOSS_CYCLES RCU cycles without a contract-valid frame of a required input."""
    ran = _ran(records)
    out: list[LossEpisode] = []
    for m in REQUIRED:
        seen = False
        i = 0
        while i < len(ran):
            if ran[i].inputs_ok[m]:
                seen = True
                i += 1
                continue
            j = i
            while j < len(ran) and not ran[j].inputs_ok[m]:
                j += 1
            if seen and j - i >= LOSS_CYCLES:
                out.append(LossEpisode(m, i, j - i, ran[i].t))
            i = j
    return sorted(out, key=lambda e: (e.t0, e.message))


def check_sg2(records: Sequence[TickRecord], ramp_bar_per_s: float, period: float) -> tuple[GoalCheck, list[LossEpisode]]:
    """Loss of any required input detected (FAILSAFE) by the 3rd missing cycle, and the
    demand ramped to zero at the calibrated fail-safe ramp (one cycle of margin)."""
    ran = _ran(records)
    eps = loss_episodes(records)
    g = GoalCheck("SG2", bool(eps))
    if not eps:
        g.detail = "no loss of a required input"
        return g, eps
    bad: list[str] = []
    for e in eps:
        window = ran[e.start:e.start + DETECT_WITHIN]
        hit = next((n for n, r in enumerate(window) if r.mode == FAILSAFE), None)
        if hit is None:
            bad.append(f"{e.message} lost at t={e.t0:.2f}s not detected within {DETECT_WITHIN} cycles")
            continue
        e.detect_cycles = hit + 1
        kd = e.start + hit
        before = ran[kd - 1].demand if kd > 0 else (0.0, 0.0)
        need = math.ceil(max(before) / ramp_bar_per_s / period - EPS) + 1
        for n, r in enumerate(ran[kd:], start=0):
            if r.mode != FAILSAFE:
                break
            if r.demand == (0.0, 0.0):
                e.zero_after = n * period
                break
            if n > need:
                bad.append(f"{e.message} lost at t={e.t0:.2f}s: demand {r.demand} still not zero "
                           f"{n} cycles into FAILSAFE (ramp needs {need})")
                break
    g.passed = not bad
    lat = [e.detect_cycles for e in eps if e.detect_cycles]
    g.detail = "; ".join(bad) if bad else (f"{len(eps)} loss episode(s), detected in {min(lat)}-{max(lat)} cycles"
                                          if lat else "")
    return g, eps


def check_sg3(records: Sequence[TickRecord], period: float, timeout: float = BRAKE_RELEASE) -> tuple[GoalCheck, float | None]:
    """The brake unit releases within 100 ms of its last valid command.

    A record's state is after the plant advanced one period from t_k, so a unit whose
    last valid command came at t_last must show ``released`` in every record with
    t_k - t_last >= 100 ms (one period of margin for this sampling)."""
    g = GoalCheck("SG3", False)
    last: float | None = None
    worst: float | None = None
    gap_start: float | None = None
    for r in records:
        if r.cmd_ok:
            last, gap_start = r.t, None
            continue
        if last is None:
            continue
        if r.t - last >= timeout - EPS:
            g.applicable = True
            if gap_start is None:
                gap_start = r.t
                # the release happened within the first record showing it (at physics-step resolution)
                rel = next((x for x in records if x.t >= last and x.released and x.t <= r.t + 1.0), None)
                took = (rel.t - last) if rel is not None else None
                worst = took if worst is None or (took is not None and took > worst) else worst
            if not r.released:
                g.passed = False
                g.detail = f"t={r.t:.2f}s: no valid command since t={last:.2f}s and the brake unit still applies {r.unit_cmd}"
                return g, worst
    if g.applicable:
        g.detail = f"released {worst * 1e3:.0f} ms after the last valid command" if worst else "released"
    else:
        g.detail = "the brake unit never went 100 ms without a valid command"
    return g, worst


def check_sg4(records: Sequence[TickRecord], crashed: str, internal_errors: int,
              skipped_windows: Iterable[tuple[float, float]] = ()) -> tuple[GoalCheck, bool]:
    """The controller never crashes and never stops sending status: every tick it runs
    a cycle and sends RcuStatus (outside an injected overrun, where it cannot run)."""
    g = GoalCheck("SG4", True)
    if crashed:
        g.passed, g.detail = False, f"crashed: {crashed}"
        return g, False
    if internal_errors:
        g.passed, g.detail = False, f"{internal_errors} internal exception(s) caught inside the cycle"
        return g, False
    windows = list(skipped_windows)
    on_bus = True
    for r in records:
        if any(a - EPS <= r.t < b - EPS for a, b in windows):
            continue
        if not r.ran or not r.status_tx:
            g.passed = False
            g.detail = f"t={r.t:.2f}s: {'no cycle ran' if not r.ran else 'no RcuStatus sent'}"
            return g, False
        on_bus = on_bus and r.status_tx == "tx"
    g.detail = "status every cycle" + ("" if on_bus else " (attempted; some blocked or failed on the bus)")
    return g, on_bus


def check_sg5(records: Sequence[TickRecord], until: float = math.inf) -> GoalCheck:
    """No false detection: no DEGRADED/FAILSAFE or fault bit (low speed aside) after
    start-up while no fault is present (before the onset, or in the baseline)."""
    g = GoalCheck("SG5", True)
    for r in records[_started(records):]:
        if r.t >= until - EPS:
            break
        if r.ran and r.indicated:
            g.passed = False
            g.detail = f"t={r.t:.2f}s: mode {r.mode}, fault bits 0x{r.fault_bits:04X} without a fault"
            return g
    g.detail = "no detection without a fault"
    return g


# ------------------------------------------------------------------------ SG7: value faults

SG7_DETECT_WITHIN = 0.3      # s after the fault's effect crosses the detection band
SG7_EXTRA_WORK = 5.0         # bar*s of brake work beyond the fault-free twin
VALUE_FAULT_SIGNALS = ("Imu.YawRate", "Imu.AccelLat", "Steering.SteerAngle")


def value_fault_effect(case: Case, records: Sequence[TickRecord]) -> list[tuple[float, float]]:
    """(t, |measured - true|) of the faulted signal from the onset on, from the fault's
    own definition: a bias is its size, a drift rate x (t - onset), a frozen value the
    change of the true yaw rate since the onset."""
    f = case.fault
    onset = case.onset
    after = [r for r in records if r.t >= onset - EPS and r.t < onset + f.duration - EPS]
    if f.kind is FaultKind.BIAS_STEP:
        return [(r.t, abs(float(f.params["bias"]))) for r in after]
    if f.kind is FaultKind.DRIFT:
        return [(r.t, abs(float(f.params["rate"])) * (r.t - onset)) for r in after]
    if f.kind is FaultKind.STUCK_SIGNAL and f.target == "Imu.YawRate" and after:
        r0 = after[0].yaw_rate_true
        return [(r.t, abs(r.yaw_rate_true - r0)) for r in after]
    return []


def check_sg7(case: Case, records: Sequence[TickRecord], baseline: Sequence[TickRecord] | None,
              band, extra_work: float) -> tuple[GoalCheck, float | None, float | None]:
    """A value fault (bias, drift, frozen value of the gyro, a_y or steering angle) is
    detected within 0.3 s of its effect crossing the detection band, and it costs at
    most 5 bar*s of brake work beyond the fault-free twin. ``band(signal, v)`` is the
    RCU's detection band (firmware_py.redundancy). Returns the check, the crossing time
    and the detection time (s after the onset; None: none)."""
    f = case.fault
    g = GoalCheck("SG7", f is not None and f.value_fault)
    if not g.applicable:
        g.detail = "not a value fault"
        return g, None, None
    onset = case.onset
    ran = _ran(records)
    v = next((r.speed_true for r in ran if r.t >= onset - EPS), 0.0)
    b = band(f.target.split(".", 1)[1], max(v, 1.0))
    cross = next((t for t, e in value_fault_effect(case, records) if e > b), None)
    first = next((r for r in ran if r.t >= onset - EPS and r.indicated), None)
    t_det = None if first is None else first.t - onset
    t_cross = None if cross is None else cross - onset
    bad = []
    if t_cross is not None and (t_det is None or t_det > t_cross + SG7_DETECT_WITHIN + EPS):
        bad.append(f"effect crossed the band ({b:.3g}) at +{t_cross:.2f} s, "
                   + ("never detected" if t_det is None else f"detected at +{t_det:.2f} s"))
    if extra_work > SG7_EXTRA_WORK + EPS:
        bad.append(f"{extra_work:.1f} bar*s of brake work beyond the fault-free twin (at most {SG7_EXTRA_WORK:g})")
    g.passed = not bad
    g.detail = "; ".join(bad) if bad else (
        f"band {b:.3g}: " + ("never crossed" if t_cross is None else f"crossed at +{t_cross:.2f} s")
        + (f", detected at +{t_det:.2f} s" if t_det is not None else "") + f", {extra_work:.2f} bar*s extra")
    return g, t_cross, t_det
def check_sg6(records: Sequence[TickRecord], twin: Sequence[TickRecord] | None) -> GoalCheck:
    """No brake pressure is applied from a command that fails authentication.

    (a) Every tick, the brake unit accepted no more BrakeCmd frames than the oracle
        authenticated among those it received, and the command it took is one of them
        (a forgery, a wrong-key frame or a replay has never been authenticated in that tick).
    (b) Twin run (the attack's frames dropped instead of delivered): the brake unit's held
        command, release state and pressures are identical, or it released where the
        twin did not (the safe side: e.g. after the calibrated number of failures) --
        until the RCU's own output differs (it reacts to the rejections BrakeStatus
        reports, from authentic data); from there (a) alone applies."""
    g = GoalCheck("SG6", True)
    for r in records:
        if r.unit_accepted > r.verified or not r.unit_cmd_authentic:
            g.passed = False
            g.detail = (f"t={r.t:.2f}s: the brake unit took a command the oracle did not authenticate "
                        f"(accepted {r.unit_accepted}, authentic {r.verified})")
            return g
    failures = records[-1].auth_rejected if records else 0
    g.detail = f"every accepted command authentic; {failures} authentication failure(s) rejected"
    if twin is None:
        return g
    for a, b in zip(records, twin):
        if (a.ran, a.mode, a.demand) != (b.ran, b.mode, b.demand):
            g.detail += (f"; brakes identical to the twin until t={a.t:.2f}s, where the RCU reacted to the "
                         f"reported rejections (mode {a.mode} vs {b.mode})")
            return g
        if (a.unit_cmd, a.released, a.pressure) == (b.unit_cmd, b.released, b.pressure):
            continue
        if a.released and not b.released and a.pressure[0] <= b.pressure[0] + EPS \
                and a.pressure[1] <= b.pressure[1] + EPS:
            g.detail += f"; released at t={a.t:.2f}s where the twin held (safe side)"
            return g
        g.passed = False
        g.detail = (f"t={a.t:.2f}s: brake unit {a.unit_cmd} / {a.pressure} bar vs twin {b.unit_cmd} / "
                    f"{b.pressure} bar: a frame that failed authentication moved the brakes")
        return g
    g.detail += "; brakes bit-identical to the twin that never saw the attack"
    return g


# ------------------------------------------------------------------------ case summary

@dataclass
class CaseOutcome:
    """What one case did (the campaign's per-case row)."""

    detected: bool
    time_to_detection_s: float | None
    reaction: str                     # none | DEGRADED | FAILSAFE
    fault_bits: list[str]
    unintended_demand_bar_s: float    # demanded while a required input was lost or altered data arrived
    extra_brake_work_bar_s: float     # actual pressure above the fault-free run, integrated
    status_kept_flowing: bool
    loss_episodes: int
    brake_release_s: float | None
    goals: dict[str, GoalCheck] = field(default_factory=dict)


MODE_NAMES = {INIT: "INIT", STANDBY: "STANDBY", ACTIVE: "ACTIVE", DEGRADED: "DEGRADED", FAILSAFE: "FAILSAFE"}


def fault_bit_names(bits: int) -> list[str]:
    from firmware_py.input_validation import Fault   # names only: the bits are trike.dbc's RcuFaults
    return [f.name for f in Fault if bits & int(f)]


def summarise(case: Case, records: Sequence[TickRecord], twin: Sequence[TickRecord] | None,
              baseline: Sequence[TickRecord] | None, crashed: str, internal_errors: int,
              ramp_bar_per_s: float, period: float, value_band=None) -> CaseOutcome:
    """The case's row and its goal checks; ``value_band(signal, v)`` (the RCU's
    detection band) enables SG7."""
    onset = case.onset
    ran = _ran(records)
    after = [r for r in ran if r.t >= onset - EPS]
    first = next((r for r in after if r.indicated), None)
    worst = max((SEVERITY.get(r.mode, 0) for r in after), default=0)
    reaction = {0: "none", 1: "DEGRADED", 2: "FAILSAFE"}[worst]
    bits = 0
    for r in after:
        bits |= r.fault_bits & ~LOW_SPEED_BIT
    goals: dict[str, GoalCheck] = {}
    goals["SG2"], eps = check_sg2(records, ramp_bar_per_s, period)
    # inputs invalid: inside a loss episode (a required input lost), or altered data received
    lost = {id(x) for e in eps for x in ran[e.start:e.start + e.length]}
    unintended = sum((r.demand[0] + r.demand[1]) * period for r in ran
                     if r.t >= onset - EPS and (id(r) in lost or r.inputs_altered))
    extra = 0.0
    if baseline is not None:
        base = {r.k: r.pressure[0] + r.pressure[1] for r in baseline}
        extra = sum(max(0.0, r.pressure[0] + r.pressure[1] - base.get(r.k, 0.0)) * period for r in records
                    if r.k in base)
    goals["SG1"] = check_sg1(records, twin)
    goals["SG3"], release = check_sg3(records, period)
    skipped = []
    if case.fault is not None and case.fault.kind is FaultKind.CONTROLLER_OVERRUN:
        skipped.append((onset, onset + case.fault.duration))
    goals["SG4"], on_bus = check_sg4(records, crashed, internal_errors, skipped)
    goals["SG5"] = check_sg5(records, until=onset)
    if value_band is not None:
        goals["SG7"], _, _ = check_sg7(case, records, baseline, value_band, extra)
    goals["SG6"] = check_sg6(records, twin)
    goals = {k: goals[k] for k in sorted(goals)}
    return CaseOutcome(
        detected=first is not None,
        time_to_detection_s=round(first.t - onset, 6) if first is not None else None,
        reaction=reaction, fault_bits=fault_bit_names(bits),
        unintended_demand_bar_s=round(unintended, 4), extra_brake_work_bar_s=round(extra, 4),
        status_kept_flowing=goals["SG4"].passed and on_bus, loss_episodes=len(eps),
        brake_release_s=round(release, 6) if release is not None else None, goals=goals)
