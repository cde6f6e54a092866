"""The one detection pipeline: decoded MAVLink messages in, fault events out.

    Aligner (per sysid ticks) -> ResidualGenerator (HW + kinematic residuals) -> MLP -> Decider

Replay, evaluation and the live daemon all drive this class; none of them has its own copy of
the logic. `feed` returns what each message produced (a FeedResult: the ticks taken with their residuals,
class probabilities and events); the callers do their outputs (logs, alerts) from that value.

Ticks are taken at the model's rate: faster streams are decimated (their interval means of inputs,
gyro and accelerometer averaged over the model's interval), and a vehicle whose ticks come slower
than the model's rate, or without control inputs, gets no classification at all (it is reported as
"model does not apply", never as a fault). Neither does a vehicle whose autopilot's HEARTBEAT names
a type the model is not for (VEHICLE_TYPES); one that sends no HEARTBEAT is taken to be of the
model's type.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field, replace
from typing import Any, NamedTuple

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from quadfdi.core.profile import Autopilot, VehicleProfile

from .align import Aligner
from .bundle import Bundle
from .calibration import (
    CalibrationWatch,
    channel_columns,
    gate,
    recorded_evidence_kinds,
    recorded_gates,
    recorded_medians,
)
from .decision import Decider, DecisionRule, Event
from .flight_gate import FlightGate, recorded_flight_gate
from .imu_lag import LagTolerantGenerator
from .residuals import BASE_FEATURES, FEATURES, HW_HORIZONS, ModelArrays, ResidualGenerator
from .thrust_gate import ThrustGate, full_thrust
from .tick import Tick

#: Up to this many missing ticks (lost ATTITUDE packets) are filled in by linear interpolation
#: between their neighbours; a longer gap restarts the model state (no classification until the
#: residual windows have filled again).
MAX_FILL = 3
#: Per sensor (z, roll, pitch, yaw), the feature whose sign and size measure a step in it, for the
#: decider's return-step check: the altitude step scan's t statistic, the shortest gyro residuals.
STEP_FEATURES = ("stepscan_z", "gyro0.5_roll", "gyro0.5_pitch", "gyro0.5_yaw")
_STEP_INDEX = np.array([FEATURES.index(f) for f in STEP_FEATURES], np.int64)
#: The MAV_TYPEs (from the vehicle's autopilot HEARTBEAT) the model applies to.
VEHICLE_TYPES = frozenset({mavlink.MAV_TYPE_QUADROTOR})
#: The IMU messages the aligner takes the specific force from (for saying which may be late).
_IMU_MESSAGES = "HIGHRES_IMU, SCALED_IMU or RAW_IMU"


#: The MAV_AUTOPILOT values of each profile's autopilot (this project's simulator sends GENERIC); OTHER: any.
AUTOPILOTS = {Autopilot.QUADFDI: frozenset({mavlink.MAV_AUTOPILOT_GENERIC}),
              Autopilot.ARDUPILOT: frozenset({mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA}),
              Autopilot.PX4: frozenset({mavlink.MAV_AUTOPILOT_PX4}), Autopilot.OTHER: None}


def autopilot_name(autopilot: int) -> str:
    """MAV_AUTOPILOT's name without its prefix (`ARDUPILOTMEGA` for 3), or the number."""
    entry = mavlink.enums["MAV_AUTOPILOT"].get(autopilot)
    return str(autopilot) if entry is None else entry.name.removeprefix("MAV_AUTOPILOT_")


def _model_for(autopilots: frozenset[int] | None) -> str:
    if autopilots == AUTOPILOTS[Autopilot.QUADFDI]:
        return "this project's simulator"
    return " or ".join(autopilot_name(a) for a in sorted(autopilots or ()))


def vehicle_type_name(mav_type: int) -> str:
    """MAV_TYPE's name without its prefix (`SUBMARINE` for 12), or the number for a value the dialect lacks."""
    entry = mavlink.enums["MAV_TYPE"].get(mav_type)
    return str(mav_type) if entry is None else entry.name.removeprefix("MAV_TYPE_")


class Reason(str):
    """Why the model does not apply: the full text (stderr, /fdi/state, summaries) with a `short` form
    for a STATUSTEXT, which holds at most 50 characters."""

    short: str

    def __new__(cls, text: str, short: str) -> Reason:
        reason = super().__new__(cls, text)
        reason.short = short
        return reason

    def __getnewargs__(self) -> tuple[str, str]:  # so a summary holding one pickles (worker processes)
        return str(self), self.short


#: The reason when every tick had too little thrust to be in the air (the model describes flight only).
ON_GROUND = Reason("on the ground (too little thrust to fly)", "on the ground")
#: How the reason starts when the vehicle's residuals spread wider than its training (models/calibration.py).
OUT_OF_CALIBRATION = "out of calibration"
#: The reason when nothing else is wrong but nothing was classified (also what a warm-up looks like).
UNCLASSIFIED = Reason("not enough clean history to classify", "no clean history")


class Tally(NamedTuple):
    """A vehicle's tick counters at one moment; `minus` an earlier one gives what happened in between."""

    ticks: int
    classified: int
    slow: int
    no_inputs: int
    no_altitude: int
    no_imu: int
    held: int
    on_ground: int
    uncalibrated: int

    def minus(self, earlier: Tally) -> Tally:
        """What was counted between `earlier` and this tally."""
        return Tally(*(now - then for now, then in zip(self, earlier, strict=True)))


@dataclass
class VehicleState:
    """One vehicle's detection state and what a summary or a ground station wants to show."""

    residuals: ResidualGenerator | LagTolerantGenerator
    decider: Decider
    first_t: float | None = None
    ticks: int = 0  # ticks taken at the model rate
    classified: int = 0  # ticks the model ran on: residuals and a class (residuals only without a classifier)
    slow: int = 0  # ticks that came after one or more missing ticks
    no_inputs: int = 0  # ticks without control inputs
    no_altitude: int = 0  # ticks without an altitude
    no_imu: int = 0  # ticks without the IMU's specific force (not classified: the altitude residuals need it)
    on_ground: int = 0  # ticks under too little thrust to be in the air (models/thrust_gate.py): not modelled
    uncalibrated: int = 0  # classified ticks on which the vehicle was out of calibration (no sensor fault raised)
    filled: int = 0  # missing ticks filled in by interpolation
    held: int = 0  # ticks dropped (then filled in) because an altitude, input or IMU message was lost
    gappy: float = 0.0  # running share of ticks that came after a gap
    previous: Tick | None = None  # the latest tick taken
    events: list[Event] = field(default_factory=list)
    pending: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None  # ticks skipped by decimation: sums
    mav_type: int | None = None  # MAV_TYPE of the vehicle's autopilot HEARTBEAT; None: none seen
    autopilot: int | None = None  # MAV_AUTOPILOT of that HEARTBEAT; None: none seen
    model_autopilots: frozenset[int] | None = None  # the MAV_AUTOPILOTs the model is for; None: any
    gate: ThrustGate | None = None  # which ticks are in the air; None: all
    calibration: CalibrationWatch | None = None  # the live residual spread against training; None: not watched
    flight_gate: FlightGate | None = None  # the flight's own evidence gate (models/flight_gate.py); None: none

    @property
    def last_t(self) -> float | None:
        """Flight time of the latest tick taken."""
        return None if self.previous is None else self.previous.t

    @property
    def type_applies(self) -> bool:
        """Whether the vehicle is of a type and flies an autopilot the model is for (or has not said)."""
        return (self.mav_type is None or self.mav_type in VEHICLE_TYPES) and (
            self.autopilot is None or self.model_autopilots is None or self.autopilot in self.model_autopilots)

    def tally(self) -> Tally:
        """The tick counters now (for judging over a stretch of time: the difference of two tallies)."""
        return Tally(self.ticks, self.classified, self.slow, self.no_inputs, self.no_altitude, self.no_imu, self.held,
                     self.on_ground, self.uncalibrated)

    def applicability(self, rate_hz: float, inputs: str = "ACTUATOR_CONTROL_TARGET", altitude: str = "ALTITUDE",
                      since: Tally | None = None) -> Reason | None:
        """Why the model does not apply to this vehicle, or None when it does: over the whole run, or
        over the ticks after the tally `since` (the live view). `inputs` and `altitude` are the messages
        the aligner takes them from."""
        n = self.tally() if since is None else self.tally().minus(since)
        if self.mav_type is not None and self.mav_type not in VEHICLE_TYPES:
            name = vehicle_type_name(self.mav_type)
            return Reason(f"vehicle type {name}", f"type {name}")
        if not self.type_applies:
            name = autopilot_name(self.autopilot)
            return Reason(f"autopilot {name}: the model was made for {_model_for(self.model_autopilots)}; "
                          "identify one from this vehicle's logs", f"autopilot {name}")
        if n.ticks == 0 and n.held == 0:
            return Reason("no ATTITUDE ticks", "no ATTITUDE")
        if n.no_inputs > 0.5 * n.ticks:
            return Reason(f"no control inputs ({inputs}) at the tick rate", "no control inputs")
        if n.no_altitude > 0.5 * n.ticks:
            return Reason(f"no altitude ({altitude}) at the tick rate", "no altitude")
        if n.no_imu > 0.5 * n.ticks:
            return Reason(f"no IMU ({_IMU_MESSAGES}) at the tick rate", "no IMU")
        if n.held > 0.5 * n.ticks:
            return Reason(f"altitude, control inputs or IMU arrive slower than the model's {rate_hz:g} Hz "
                          f"or are lost ({altitude}, {inputs}, {_IMU_MESSAGES})", "alt/inputs/IMU slow")
        if n.slow > 0.5 * n.ticks:
            return Reason(f"ticks (ATTITUDE) arrive slower than the model's {rate_hz:g} Hz", "ATTITUDE too slow")
        if self.calibration is not None and n.uncalibrated > 0.5 * n.classified:
            text, short = self.calibration.describe()
            return Reason(f"{OUT_OF_CALIBRATION}: {text}; no sensor fault is raised until it is back",
                          f"out of cal: {short}")
        if n.on_ground == n.ticks:
            return ON_GROUND
        return UNCLASSIFIED if n.classified == 0 else None


#: A tick is taken at the model rate once this share of the model's period has passed since the last one taken.
TAKE_FRACTION = 0.9


def decimated(ticks: Iterable[Tick], period: float) -> list[Tick]:
    """Offline, the ticks of one vehicle that Pipeline.tick takes at the model's `period`, each with its
    interval's means (identification fits what detection will see); held ticks are not dropped here."""
    taken: list[Tick] = []
    pending, last_t = None, None
    for tick in ticks:
        if tick.reset:
            pending = None
        elif last_t is not None and tick.t - last_t < TAKE_FRACTION * period:
            pending = _accumulate(pending, tick)
            continue
        if pending is not None:
            tick, pending = _interval_mean(_accumulate(pending, tick), tick), None
        taken.append(tick)
        last_t = tick.t
    return taken


def _accumulate(pending: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None,
                tick: Tick) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    """Add a tick's interval means (inputs, gyro, accelerometer) to the running sums."""
    if pending is None:
        return 1, tick.u.copy(), tick.gyro.copy(), tick.accel.copy()
    n, u, gyro, accel = pending
    return n + 1, u + tick.u, gyro + tick.gyro, accel + tick.accel


def _interval_mean(pending: tuple[int, np.ndarray, np.ndarray, np.ndarray], tick: Tick) -> Tick:
    """The tick with the means over the model interval of the inputs, gyro and accelerometer: a
    50 Hz stream's samples are 20 ms means, the model's ticks 100 ms ones (NaN where any is missing); the
    compass reading and GPS altitude are the latest, with their ages."""
    n, u, gyro, accel = pending
    return Tick(tick.sysid, tick.t, tick.y, gyro / n, accel / n, u / n, tick.reset, tick.held, tick.compass,
                tick.gps)


@dataclass(frozen=True, slots=True)
class TickResult:
    """One tick taken at the model rate and what it produced (for the outputs: logs, graphs, alerts)."""

    state: VehicleState  # the vehicle's state (live: it goes on changing with later ticks)
    tick: Tick  # the tick as the model took it (interval means; reset when the decider restarted)
    residual: np.ndarray | None  # shortest-horizon residuals (z, roll, pitch, yaw); None: not classified
    proba: np.ndarray | None  # class probabilities; None: not classified
    events: list[Event]


@dataclass(frozen=True, slots=True)
class FeedResult:
    """What one message produced: the ticks it made the model take (none, or one on an ATTITUDE), their
    events, and, for a HEARTBEAT of a vehicle's autopilot, that vehicle's state."""

    ticks: tuple[TickResult, ...] = ()
    heartbeat: VehicleState | None = None

    @property
    def events(self) -> list[Event]:
        """The events of the ticks taken (usually none)."""
        return [event for taken in self.ticks for event in taken.events]


#: What most messages produce.
NOTHING = FeedResult()


class Pipeline:
    """Feed messages; get what each produced. One instance handles any number of vehicles independently."""

    def __init__(self, bundle: Bundle, aligner: Aligner | None = None, rule: DecisionRule | None = None) -> None:
        self.bundle = bundle
        self.aligner = aligner or Aligner()
        self.rule = rule or bundle.rule
        self.model = ModelArrays.of(bundle.hw)
        self.period = 1.0 / self.model.rate_hz
        self.vehicles: dict[int, VehicleState] = {}
        #: The autopilots the model was made for (its profile's; a model without one: this project's simulator).
        self.autopilots = AUTOPILOTS[(bundle.profile or VehicleProfile()).autopilot]
        self._medians, self._gates = recorded_medians(bundle), recorded_gates(bundle)
        self._columns = channel_columns(bundle.features, recorded_evidence_kinds(bundle))
        self._flight_gate = recorded_flight_gate(bundle.info) if bundle.mlp is not None else None
        profile = self.aligner.profile
        self._gate = (full_thrust(profile), profile.airborne_thrust) if profile.airborne_thrust > 0 else None

    def warm_up(self) -> None:
        """Compile the residual and classifier kernels now (seconds on a fresh checkout), on a
        throwaway hover, so that a live stream's first ticks do not pile up behind the compiler."""
        residuals = ResidualGenerator(self.model)
        y, gyro, accel, u = np.array([2.0, 0, 0, 0]), np.zeros(3), np.array([0, 0, -9.81]), np.array([10.0, 0, 0, 0])
        for k in range(residuals.need + 1):
            raw = residuals.update(Tick(0, k * self.period, y, gyro, accel, u, k == 0))
        if raw is not None and self.bundle.mlp is not None:
            self.bundle.mlp.predict_proba_one(self.bundle.scale(raw))

    def applicability(self, state: VehicleState, since: Tally | None = None) -> Reason | None:
        """`VehicleState.applicability` at this pipeline's rate and with its aligner's messages."""
        return state.applicability(self.model.rate_hz, self.aligner.inputs_message, self.aligner.altitude_message,
                                   since)

    def feed(self, msg: Any) -> FeedResult:
        """One decoded MAVLink message; what it produced (usually NOTHING)."""
        if msg.get_type() == "HEARTBEAT":
            state = self._heartbeat(msg)
            return NOTHING if state is None else FeedResult(heartbeat=state)
        fed = NOTHING
        for tick in self.aligner.feed(msg):  # (none, or one on an ATTITUDE)
            taken = self.tick(tick)
            if taken is not None:
                fed = FeedResult((*fed.ticks, taken))
        return fed

    def run(self, messages: Iterable[Any]) -> list[Event]:
        """Every message of a recorded flight, in order; all events."""
        events: list[Event] = []
        for msg in messages:
            fed = self.feed(msg)
            if fed.ticks:  # (most messages take none: no list for them)
                events.extend(fed.events)
        return events

    def _vehicle(self, sysid: int) -> VehicleState:
        """The state of vehicle `sysid`, created on its first tick or HEARTBEAT."""
        state = self.vehicles.get(sysid)
        if state is None:
            state = self.vehicles[sysid] = VehicleState(
                self.residual_generator(), Decider(self.rule, sysid), model_autopilots=self.autopilots,
                gate=None if self._gate is None else ThrustGate(*self._gate),
                calibration=None if self._medians is None else CalibrationWatch(self._medians, self.model.rate_hz),
                flight_gate=None if self._flight_gate is None else
                FlightGate(self._flight_gate, self.bundle.features, self.model.rate_hz))
        return state

    def residual_generator(self) -> ResidualGenerator | LagTolerantGenerator:
        """A vehicle's residual generator (a lag-tolerant model's runs one per IMU lag: models.imu_lag). Without a
        classifier only the shortest-horizon HW residuals are
        used (a residuals-only model): they are defined once their own window is full (about 1.5 s
        rather than the 7 s every feature needs), so they start that much sooner after each start."""
        info = self.bundle.info
        features, lags = self.bundle.features or BASE_FEATURES, self.bundle.imu_lags
        compass_lag, gps_lag = float(info.get("compass_lag_s", 0.0)), float(info.get("gps_lag_s", 0.0))
        residuals = ResidualGenerator(self.model, features, compass_lag, gps_lag) if lags == (0.0,) else \
            LagTolerantGenerator(self.model, features, lags, compass_lag, gps_lag)
        if self.bundle.mlp is None:
            nfit, ahead, _, _ = HW_HORIZONS[0].samples(self.model.rate_hz)
            residuals.need = nfit + ahead + 2  # as history_needed counts the HW horizon's ticks
        return residuals

    def _heartbeat(self, msg: Any) -> VehicleState | None:
        """A HEARTBEAT says what the vehicle is when it comes from its autopilot: component
        MAV_COMP_ID_AUTOPILOT1 and an autopilot other than MAV_AUTOPILOT_INVALID (ground stations,
        companion computers and our own daemon send that; a gimbal or camera of the vehicle may send
        another autopilot value, but from a component of its own). The vehicle's state when it does."""
        if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID or msg.get_srcComponent() != mavlink.MAV_COMP_ID_AUTOPILOT1:
            return None
        state = self._vehicle(msg.get_srcSystem())
        state.mav_type, state.autopilot = msg.type, msg.autopilot
        return state

    def tick(self, tick: Tick) -> TickResult | None:
        """One aligned tick through residuals, classifier and decider; None when it was not taken (decimated
        to the model rate, or held over and so dropped to be filled in)."""
        state = self._vehicle(tick.sysid)
        if tick.reset:
            state.pending = None
        if state.last_t is not None and not tick.reset and tick.t - state.last_t < TAKE_FRACTION * self.period:
            state.pending = _accumulate(state.pending, tick)
            return None
        if tick.held and not tick.reset and state.last_t is not None and state.pending is None:
            # at the model's rate, a lost ALTITUDE, input or IMU message: a held-over value would read
            # as a step in the residuals, so the tick counts as lost and is filled in from its
            # neighbours (in a faster stream a held sub-tick is one of the means averaged)
            state.held += 1
            return None
        if state.pending is not None:  # faster than the model rate: the tick gets its interval's means
            tick = _interval_mean(_accumulate(state.pending, tick), tick)
            state.pending = None
        missing = 0 if state.last_t is None else round((tick.t - state.last_t) / self.period) - 1
        # a stream that is USUALLY slower than the model's rate is not filled in: it does not apply
        state.gappy = 0.9 * state.gappy + 0.1 * (missing > 0)
        late = missing > MAX_FILL or (missing > 0 and state.gappy > 0.5)
        state.slow += missing > 0
        if state.previous is not None and not (tick.reset or late) and missing > 0:
            self._fill(state, state.previous, tick, missing)
        if state.first_t is None:
            state.first_t = tick.t
        state.ticks += 1
        if not np.all(np.isfinite(tick.u)):
            state.no_inputs += 1
        if tick.y[0] != tick.y[0]:
            state.no_altitude += 1
        imu = math.isfinite(tick.accel[0] + tick.accel[1] + tick.accel[2])  # (np.isfinite costs 2 us a tick)
        state.no_imu += not imu
        grounded = state.gate is not None and tick.u[0] == tick.u[0] and not state.gate.update(tick.t, tick.u[0])
        if grounded:  # on the ground the model does not apply: no history, no class, a fresh start in the air
            state.on_ground += 1
            imu = False
        if tick.reset or late or grounded or not state.type_applies:  # (another vehicle type or autopilot: never)
            state.decider.reset()
            tick = replace(tick, reset=True, held=False)
        state.previous = tick
        if imu:
            raw = state.residuals.update(tick)
        else:  # without the specific force the altitude residuals are meaningless: no history, no class
            state.residuals.run, raw = 0, None
        if raw is None:
            residual = proba = None
            events = state.decider.update(tick.t, None)
            if state.flight_gate is not None:  # the residuals start again: so does the gate's warm-up
                state.flight_gate.restart()
        else:
            residual = raw[:4]
            state.classified += 1
            # (a watch only comes with a classifier: models/calibration.py recorded_medians)
            uncalibrated = state.calibration is not None and state.calibration.update(raw, bool(state.decider.active))
            state.uncalibrated += uncalibrated
            if self.bundle.mlp is None or uncalibrated:  # residuals only: no classifier yet, or no class to trust
                proba = None
                events = state.decider.update(tick.t, None)
            else:
                scaled = self.bundle.scale(raw)
                proba = self.bundle.mlp.predict_proba_one(scaled)
                if self._gates is not None:
                    proba = gate(proba, scaled, self._columns, self._gates)
                if state.flight_gate is not None:
                    proba = state.flight_gate.apply(proba, scaled, state.decider.active)
                events = state.decider.update(tick.t, proba, raw[_STEP_INDEX])
        state.events.extend(events)
        return TickResult(state, tick, residual, proba, events)

    def _fill(self, state: VehicleState, before: Tick, after: Tick, missing: int) -> None:
        """Feed `missing` ticks interpolated between two received ones (no classification on them)."""
        for i in range(1, missing + 1):
            a = i / (missing + 1)
            state.residuals.update(Tick(after.sysid, before.t + a * (after.t - before.t),
                                        before.y + a * (after.y - before.y),
                                        before.gyro + a * (after.gyro - before.gyro),
                                        before.accel + a * (after.accel - before.accel),
                                        before.u + a * (after.u - before.u)))
            state.decider.update(before.t + a * (after.t - before.t), None)
            state.filled += 1
