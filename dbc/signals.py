"""Which DBC signal carries which field of the vectors: ONE declared table, and its views.

The tables :data:`CONTROLS`, :data:`STATE` and :data:`STATUS` name, for every field of
:class:`~dbc.vectors.Controls`, :class:`~dbc.vectors.MachineState` and
:class:`~dbc.vectors.OperatorStatus`, the message and signal that carry it and how the
value is converted. The DBC holds ids, scalings and cycle times; this table holds only
which field goes where. Everything else is derived from it:

- the scalar views both ECUs use: :func:`controls_to_messages` /
  :func:`controls_from_values`, :func:`state_to_messages` / :func:`state_from_values`,
  :func:`status_to_messages` / :func:`status_from_values`;
- the column-wise view logs and views use: :func:`controls_arrays_from_values` (the
  same conversions, on arrays of raw values);
- which signal carries a field unchanged: :func:`signal_of` (for sampling a log);
- which nodes send what: :func:`operator_nodes` and :func:`machine_nodes`, the DBC
  senders of the tables' messages.

Conversions (:class:`Carrier` ``kind``)::

    value      signal = field x scale                 (% for fractions: scale 100)
    integer    signal = int(field)
    angle      signal = field wrapped into [-180, 180) deg
    magnitude  signal = |field| x scale               (sent only, or read back unsigned)
    name       signal = the DBC value name the field holds (str)
    choice     signal = the value name paired with the field's value in ``names``
    gear       signal = int(field); reads GEAR_n as n, any other name as 0

A BJM1 lever is one :class:`LeverAxis` (four signals: neutral, the two sides, position);
DM1 is :mod:`dbc.diagnostics`' business, one message per node.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from functools import lru_cache
from typing import Any, Literal

import numpy as np
from cantools.database.can import Database
from numpy.typing import ArrayLike

from dbc.contract import load_database
from dbc.diagnostics import Fault, dm1_faults, dm1_message_of, dm1_values
from dbc.vectors import Controls, MachineState, OperatorStatus

SignalValues = dict[str, float | int | str]
ValuesOf = Callable[[str], Mapping[str, Any]]
#: The whole payload of a message that came longer than its frame (``parser.payload``).
PayloadOf = Callable[[str], bytes | None]
Kind = Literal["value", "integer", "angle", "magnitude", "name", "choice", "gear"]


def wrap_degrees(angle: float) -> float:
    """``angle`` in [-180, 180)."""
    return (angle + 180.0) % 360.0 - 180.0


@dataclass(frozen=True)
class Carrier:
    """One field carried by one DBC signal (see the module docstring for ``kind``).

    ``primary``: the signal the field is read back from (False for a second signal
    that only repeats it, e.g. CCVS1's unsigned speed); ``default``: what an unnamed raw
    value of a ``choice`` reads as.
    """

    field: str
    message: str
    signal: str
    kind: Kind = "value"
    scale: float = 1.0
    names: tuple[tuple[Any, str], ...] = ()
    default: Any = None
    primary: bool = True

    def encode(self, value: Any) -> float | int | str:
        kind = self.kind
        if kind == "value":
            return value if self.scale == 1.0 else value * self.scale
        if kind in ("integer", "gear"):
            return int(value)
        if kind == "angle":
            return wrap_degrees(value)
        if kind == "magnitude":
            return abs(value) * self.scale
        if kind == "name":
            return str(value)
        key = (value > 0) - (value < 0) if isinstance(value, int | float) else value
        for field_value, name in self.names:
            if field_value == key:
                return name
        raise ValueError(f"{self.field} = {value!r} has no {self.message}.{self.signal} value")

    def decode(self, raw: Any) -> Any:
        """The field from the decoded signal (enums as their value names)."""
        kind = self.kind
        if kind == "value":
            return float(raw) if self.scale == 1.0 else float(raw) / self.scale
        if kind == "integer":
            return int(raw)
        if kind in ("angle",):
            return float(raw)
        if kind == "magnitude":
            return float(raw) / self.scale
        if kind == "name":
            if isinstance(raw, str):
                return raw
            return str(raw) if self.default is None else self.default
        if kind == "gear":
            if isinstance(raw, str):
                return int(raw.removeprefix("GEAR_")) if raw.startswith("GEAR_") else 0
            return int(raw)
        return next((v for v, name in self.names if name == raw), self.default)

    def decode_array(self, raw: np.ndarray, db: Database) -> np.ndarray:
        """:meth:`decode` over raw values (enums as raw numbers), as floats."""
        kind = self.kind
        raw = np.asarray(raw, dtype=np.float64)
        if kind in ("value", "magnitude"):
            return raw if self.scale == 1.0 else raw / self.scale
        if kind in ("integer", "angle"):
            return raw
        choices = _choices(db, self.message, self.signal)
        if kind == "gear":
            out = raw.copy()
            for number, name in choices.items():
                out[raw == number] = self.decode(name)
            return out
        if kind == "choice":
            out = np.full(raw.shape, float(self.default))
            for number, name in choices.items():
                out[raw == number] = float(self.decode(name))
            return out
        raise ValueError(f"{self.field}: a {kind} field has no numeric column view")


@dataclass(frozen=True)
class LeverAxis:
    """One BJM1 joystick axis carrying a lever command in -1..1 (J1939-71: an unsigned
    position and which side of neutral the lever is on)."""

    field: str
    message: str
    prefix: str  # "Y_Axis"
    negative: str  # the negative side's status name part, e.g. "Back"
    positive: str  # the positive side's, e.g. "Forward"
    negative_is_plus: bool  # a positive lever command is the axis's negative side

    @property
    def neutral_signal(self) -> str:
        return f"{self.prefix}NeutralStatus"

    @property
    def negative_signal(self) -> str:
        return f"{self.prefix}{self.negative}Status"

    @property
    def positive_signal(self) -> str:
        return f"{self.prefix}{self.positive}Status"

    @property
    def position_signal(self) -> str:
        return f"{self.prefix}Position"

    def encode(self, lever: float) -> SignalValues:
        on_negative = lever > 0 if self.negative_is_plus else lever < 0
        on_positive = lever < 0 if self.negative_is_plus else lever > 0
        return {
            self.neutral_signal: _IN_NEUTRAL if lever == 0 else "NOT_IN_NEUTRAL",
            self.negative_signal: _ON_NEGATIVE if on_negative else "NOT_ON_NEGATIVE_SIDE",
            self.positive_signal: _ON_POSITIVE if on_positive else "NOT_ON_POSITIVE_SIDE",
            self.position_signal: abs(lever) * 100.0,
        }

    def lever(self, neutral: Any, on_negative: Any, on_positive: Any, position_pct: Any) -> Any:
        """The one rule for reading a lever off the axis, for scalars (bools, float) and
        numpy arrays alike: 0 in neutral, and 0 when neither or both sides are reported
        (no plausible deflection); else +-position / 100 with the sign of the side."""
        plus, minus = (
            (on_negative, on_positive) if self.negative_is_plus else (on_positive, on_negative)
        )
        sign = (plus * 1.0 - minus * 1.0) * (1.0 - neutral * 1.0)
        return sign * (position_pct / 100.0) + 0.0  # + 0.0: no negative zero

    def decode(self, v: Mapping[str, Any]) -> float:
        """The lever (-1..1) from the message's decoded values (enums as names)."""
        return float(
            self.lever(
                v[self.neutral_signal] == _IN_NEUTRAL,
                v[self.negative_signal] == _ON_NEGATIVE,
                v[self.positive_signal] == _ON_POSITIVE,
                float(v[self.position_signal]),
            )
        )

    def decode_array(self, v: Mapping[str, np.ndarray], db: Database) -> np.ndarray:
        def is_value(signal: str, name: str) -> np.ndarray:
            raws = [k for k, n in _choices(db, self.message, signal).items() if n == name]
            return np.isin(v[signal], raws)

        return np.asarray(
            self.lever(
                is_value(self.neutral_signal, _IN_NEUTRAL),
                is_value(self.negative_signal, _ON_NEGATIVE),
                is_value(self.positive_signal, _ON_POSITIVE),
                v[self.position_signal],
            ),
            dtype=np.float64,
        )


#: The status values (DBC value names) the lever rule reads.
_IN_NEUTRAL, _ON_NEGATIVE, _ON_POSITIVE = "IN_NEUTRAL", "ON_NEGATIVE_SIDE", "ON_POSITIVE_SIDE"
_DIRECTIONS = ((1, "FORWARD"), (0, "NEUTRAL"), (-1, "REVERSE"))
_MPS_TO_KMH = 3.6

# --- the table ------------------------------------------------------------------------------

#: The operator's commands. Lift is the BJM1 Y axis (raise = back, the negative side;
#: lower = forward), tilt the X axis (roll back = left, the negative side; dump = right);
#: fractions travel in %.
CONTROLS: tuple[Carrier | LeverAxis, ...] = (
    Carrier("direction", "MACHINE_CONTROLS", "Direction", "choice", names=_DIRECTIONS, default=0),
    Carrier(
        "kickdown",
        "MACHINE_CONTROLS",
        "KickDown",
        "choice",
        names=((True, "ON"), (False, "OFF")),
        default=False,
    ),
    Carrier("throttle", "MACHINE_CONTROLS", "ThrottleRequest", scale=100.0),
    Carrier("brake", "MACHINE_CONTROLS", "ServiceBrake", scale=100.0),
    Carrier("steering", "MACHINE_CONTROLS", "SteeringLever", scale=100.0),
    Carrier("gear_request", "MACHINE_CONTROLS", "GearRequest", "gear"),
    LeverAxis("tilt", "BJM1", "X_Axis", "Left", "Right", negative_is_plus=True),
    LeverAxis("lift", "BJM1", "Y_Axis", "Back", "Forward", negative_is_plus=True),
)

#: BJM1's levers echoed in the E2E-protected MACHINE_CONTROLS (BJM1 has no CRC of its own:
#: the plant takes its levers only while they agree with the echo, :func:`checked_levers`).
LEVER_ECHOES: tuple[Carrier, ...] = (
    Carrier("tilt", "MACHINE_CONTROLS", "TiltLeverEcho", scale=100.0),
    Carrier("lift", "MACHINE_CONTROLS", "LiftLeverEcho", scale=100.0),
)

#: The machine's state (every machine-side node also sends its DM1). Orientation is
#: wrapped into [-180, 180) deg; CCVS1 repeats |speed| in km/h; the gear ratio travels
#: unsigned (the gear's sign says the direction).
STATE: tuple[Carrier, ...] = (
    Carrier("demand_torque_pct", "EEC1", "DriversDemandEnginePercentTorque"),
    Carrier("engine_torque_pct", "EEC1", "ActualEnginePercentTorque"),
    Carrier("engine_speed_rpm", "EEC1", "EngineSpeed"),
    Carrier("fuel_rate_lph", "LFE1", "EngineFuelRate"),
    Carrier("selected_gear", "ETC2", "TransmissionSelectedGear", "integer"),
    Carrier("gear_ratio", "ETC2", "TransmissionActualGearRatio", "magnitude"),
    Carrier("current_gear", "ETC2", "TransmissionCurrentGear", "integer"),
    Carrier("x_m", "VEHICLE_POSE", "PositionX"),
    Carrier("z_m", "VEHICLE_POSE", "PositionZ"),
    Carrier("theta_deg", "VEHICLE_POSE", "Orientation", "angle"),
    Carrier("collision", "VEHICLE_MOTION", "Collision", "name", default="NONE"),
    Carrier("speed_mps", "VEHICLE_MOTION", "Speed"),
    Carrier("articulation_deg", "VEHICLE_MOTION", "ArticulationAngle"),
    Carrier(
        "speed_mps",
        "CCVS1",
        "WheelBasedVehicleSpeed",
        "magnitude",
        scale=_MPS_TO_KMH,
        primary=False,
    ),
    Carrier(
        "brake_pressed",
        "CCVS1",
        "BrakeSwitch",
        "choice",
        names=((True, "PRESSED"), (False, "RELEASED")),
        default=False,
    ),
    Carrier("bucket_height_m", "IMPLEMENT_STATE", "BucketHeight"),
    Carrier("bucket_angle_deg", "IMPLEMENT_STATE", "BucketAngle"),
    Carrier("lift_pressure_bar", "IMPLEMENT_STATE", "LiftCylinderPressure"),
    Carrier("tilt_pressure_bar", "IMPLEMENT_STATE", "TiltCylinderPressure"),
    Carrier("bucket_payload_kg", "PAYLOAD", "BucketPayload"),
    Carrier("receiver_payload_kg", "PAYLOAD", "ReceiverPayload"),
)

#: The operator's status (the operator node also sends its DM1).
STATUS: tuple[Carrier, ...] = (
    Carrier("phase", "OPERATOR_STATUS", "Phase", "name"),
    Carrier("cycle_count", "OPERATOR_STATUS", "CycleCount", "integer"),
    Carrier("aim_x_m", "OPERATOR_STATUS", "AimX"),
)


def _messages(table: Iterable[Carrier | LeverAxis]) -> tuple[str, ...]:
    return tuple(dict.fromkeys(c.message for c in table))


#: The messages carrying Controls.
CONTROL_MESSAGES = _messages(CONTROLS)


# --- nodes ----------------------------------------------------------------------------------


def _senders(messages: Iterable[str], db: Database) -> tuple[str, ...]:
    wanted = {n for m in messages for n in db.get_message_by_name(m).senders}
    return tuple(n.name for n in db.nodes if n.name in wanted)


@lru_cache(maxsize=4)
def operator_nodes(db: Database | None = None) -> tuple[str, ...]:
    """The DBC nodes that send the operator's controls and status (``("OPERATOR",)``)."""
    return _senders((*CONTROL_MESSAGES, *_messages(STATUS)), db or load_database())


@lru_cache(maxsize=4)
def machine_nodes(db: Database | None = None) -> tuple[str, ...]:
    """The DBC nodes that send the machine's state, in DBC order (ENGINE, TRANSMISSION,
    IMPLEMENT, VEHICLE)."""
    return _senders(_messages(STATE), db or load_database())


# --- scalar views ---------------------------------------------------------------------------


def controls_to_messages(c: Controls) -> dict[str, SignalValues]:
    """MACHINE_CONTROLS and BJM1 for the operator's commands (the levers also echoed in
    MACHINE_CONTROLS)."""
    out: dict[str, SignalValues] = {}
    for carrier in (*CONTROLS, *LEVER_ECHOES):
        values = out.setdefault(carrier.message, {})
        if isinstance(carrier, LeverAxis):
            values.update(carrier.encode(getattr(c, carrier.field)))
        else:
            values[carrier.signal] = carrier.encode(getattr(c, carrier.field))
    return out


def lever_echo_step(db: Database | None = None) -> float:
    """One step of the lever echo (a lever fraction: 1/31), from the DBC's scale."""
    db = db or load_database()
    carrier = LEVER_ECHOES[0]
    sig = db.get_message_by_name(carrier.message).get_signal_by_name(carrier.signal)
    return float(sig.scale) / carrier.scale


def checked_levers(c: Controls, values: ValuesOf, step: float) -> tuple[Controls, bool]:
    """``c`` (decoded from MACHINE_CONTROLS and BJM1) with BJM1's levers checked against
    their echo in MACHINE_CONTROLS: when a lever differs from its echo by more than one
    ``step`` (:func:`lever_echo_step`), both levers are neutral (the hydraulics hold: the
    echo alone never moves the implement) and the result says False (BJM1 implausible).
    A DBC without the echo (an older log's) checks nothing."""
    v = values(LEVER_ECHOES[0].message)
    if any(e.signal not in v for e in LEVER_ECHOES):
        return c, True
    echo = {e.field: float(e.decode(v[e.signal])) for e in LEVER_ECHOES}
    if all(abs(getattr(c, f) - x) <= step + 1e-9 for f, x in echo.items()):
        return c, True
    return dataclasses.replace(c, lift=0.0, tilt=0.0), False


def controls_from_values(values: ValuesOf) -> Controls:
    """The operator's commands from MACHINE_CONTROLS and BJM1 (``values = parser.values``).

    A direction or gear request "not available" reads as neutral / automatic.
    """
    fields: dict[str, Any] = {}
    for carrier in CONTROLS:
        v = values(carrier.message)
        if isinstance(carrier, LeverAxis):
            fields[carrier.field] = carrier.decode(v)
        else:
            fields[carrier.field] = carrier.decode(v[carrier.signal])
    return Controls(**fields)


def state_to_messages(s: MachineState, t_s: float = 0.0) -> dict[str, SignalValues]:
    """Every message the machine-side nodes send for the machine's state (``t_s``: the
    time the state is for; no state message carries it, the runtime sends SIM_TICK).
    DM1_* carry the first fault of each node."""
    del t_s
    out: dict[str, SignalValues] = {}
    for carrier in STATE:
        out.setdefault(carrier.message, {})[carrier.signal] = carrier.encode(
            getattr(s, carrier.field)
        )
    for node in machine_nodes():
        out[dm1_message_of(node)] = dm1_values(s.faults.get(node, []))
    return out


def state_from_values(values: ValuesOf, payload: PayloadOf | None = None) -> MachineState:
    """The machine's state from its frames (``values = parser.values``); faults hold the
    nodes whose DM1 reports one: every DTC of a DM1 that came by TP when ``payload``
    (``parser.payload``) is given, else the first."""
    fields: dict[str, Any] = {}
    for carrier in STATE:
        if carrier.primary:
            fields[carrier.field] = carrier.decode(values(carrier.message)[carrier.signal])
    faults: dict[str, list[Fault]] = {}
    for node in machine_nodes():
        name = dm1_message_of(node)
        active = dm1_faults(values(name), None if payload is None else payload(name))
        if active:
            faults[node] = active
    return MachineState(**fields, faults=faults)


def status_to_messages(st: OperatorStatus, faults: list[Fault]) -> dict[str, SignalValues]:
    """OPERATOR_STATUS and the operator's DM1 (first of ``faults``)."""
    out: dict[str, SignalValues] = {}
    for carrier in STATUS:
        out.setdefault(carrier.message, {})[carrier.signal] = carrier.encode(
            getattr(st, carrier.field)
        )
    for node in operator_nodes():
        out[dm1_message_of(node)] = dm1_values(faults)
    return out


def status_from_values(
    values: ValuesOf, payload: PayloadOf | None = None
) -> tuple[OperatorStatus, list[Fault]]:
    """The operator's status and active faults from OPERATOR_STATUS and its DM1 (every
    DTC of one that came by TP when ``payload`` is given)."""
    fields = {c.field: c.decode(values(c.message)[c.signal]) for c in STATUS}
    faults = []
    for node in operator_nodes():
        name = dm1_message_of(node)
        faults += dm1_faults(values(name), None if payload is None else payload(name))
    return OperatorStatus(**fields), faults


# --- column-wise view -----------------------------------------------------------------------


def controls_arrays_from_values(
    values: Mapping[str, Mapping[str, ArrayLike]], db: Database | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """:func:`controls_from_values` over arrays, for logs: ``values`` maps a message name
    to its signals as arrays of raw values (enums as raw numbers, as in
    ``bus.mcaplog.reader.DecodedLog.messages[name].signals``); value names are looked up
    in ``db`` (default: the contract).

    Returns the Controls fields per carrying message, each an array over that message's
    samples (floats; direction, gear request and kick-down as numbers), for the messages
    in ``values``: ``{"MACHINE_CONTROLS": {direction, kickdown, throttle, ...}, "BJM1":
    {tilt, lift}}``. Same conversions as the scalar view, from the same table.
    """
    db = db or load_database()
    out: dict[str, dict[str, np.ndarray]] = {}
    for carrier in CONTROLS:
        if carrier.message not in values:
            continue
        raw = {k: np.asarray(v, dtype=np.float64) for k, v in values[carrier.message].items()}
        fields = out.setdefault(carrier.message, {})
        if isinstance(carrier, LeverAxis):
            fields[carrier.field] = carrier.decode_array(raw, db)
        else:
            fields[carrier.field] = carrier.decode_array(raw[carrier.signal], db)
    return out


def _choices(db: Database, message: str, signal: str) -> dict[float, str]:
    """Raw value -> value name of an enum signal in ``db``."""
    choices: Mapping[Any, Any] = (
        db.get_message_by_name(message).get_signal_by_name(signal).choices or {}
    )
    return {float(k): str(v) for k, v in choices.items()}


# --- which signal carries a field -----------------------------------------------------------

#: Kinds whose signal holds the field's value as the bus reports it (in the field's unit;
#: a magnitude field, the gear ratio, is reported unsigned).
_UNCHANGED = ("value", "integer", "angle", "name", "magnitude")


@lru_cache(maxsize=1)
def _unchanged_carriers() -> dict[str, tuple[str, str]]:
    out: dict[str, tuple[str, str]] = {}
    for c in (*STATE, *STATUS):
        if c.primary and c.kind in _UNCHANGED and c.scale == 1.0:
            out[c.field] = (c.message, c.signal)
    return out


def signal_of(field: str) -> tuple[str, str]:
    """(message, signal) that carries a ``MachineState`` or ``OperatorStatus`` field
    unchanged (e.g. ``"speed_mps"`` -> ``("VEHICLE_MOTION", "Speed")``); KeyError for a
    field no signal carries as it is."""
    try:
        return _unchanged_carriers()[field]
    except KeyError:
        raise KeyError(f"no DBC signal carries the field {field!r}") from None
