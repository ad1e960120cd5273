"""Material that clings to the bucket (workplace ``pile.sticky_fraction``): tipping alone
leaves it in the bucket, a jolt (the dump stop hit on an on/off lever, a shake) tears it
loose, and nothing is lost on the way.

The machine stands at the receiver with a raised, loaded bucket (as in
tests/test_plant_behaviour.py) and the levers are moved as a script; what is measured is
the mass in the bucket, in the receiver and spilled.
"""

from __future__ import annotations

import pytest

from dbc.parameters import ConfigError
from dbc.vectors import Controls as C
from dbc.workplace import Workplace, load_workplace
from plant_ecu.loader import WheelLoader
from plant_ecu.machine import MachineParams
from plant_ecu.params import load_machine_params

LOAD_KG = 6000.0
TICK_S = 0.02


@pytest.fixture(scope="module")
def machine() -> MachineParams:
    return load_machine_params()


def _at_receiver(machine: MachineParams, sticky: float) -> tuple[WheelLoader, Workplace]:
    """Standing at the receiver's side board, bucket at full height, rolled back, loaded."""
    site = load_workplace(sets=[f"pile.sticky_fraction={sticky}"])
    wl = WheelLoader(machine, site)
    wl.place(
        x=site.b,
        z=9.0,
        theta_deg=90.0,
        articulation_deg=0.0,
        pin_height=4.2,
        bucket_angle_deg=40.0,
        payload_kg=LOAD_KG,
    )
    for _ in range(600):
        wl.step(C(throttle=0.5, direction=1, gear_request=1), TICK_S)
        if wl.state().collision != "NONE":
            break
    assert wl.state().collision == "RECEIVER"  # the tyres at the side board, bucket over it
    return wl, site


def _ramp_tilt(wl: WheelLoader, start: float, end: float, seconds: float) -> None:
    """Move the tilt lever proportionally (a smooth hand) from ``start`` to ``end``."""
    n = round(seconds / TICK_S)
    for i in range(1, n + 1):
        wl.step(C(throttle=1.0, tilt=start + (end - start) * i / n), TICK_S)


def _tip_gently(wl: WheelLoader) -> None:
    """Tilt out with a proportional lever and let it go before the dump stop (no jolt),
    then wait 8 s: the loose material has long gone."""
    _ramp_tilt(wl, 0.0, -1.0, 0.3)
    while wl.state().bucket_angle_deg > -28.0:
        wl.step(C(throttle=1.0, tilt=-1.0), TICK_S)
    _ramp_tilt(wl, -1.0, 0.0, 0.3)
    assert wl.state().bucket_angle_deg > -40.0  # short of the stop
    wl.step(C(throttle=1.0), 8.0)


def _bucket(wl: WheelLoader) -> float:
    return wl.state().bucket_payload_kg


def _conserved(wl: WheelLoader) -> float:
    s = wl.state()
    return s.bucket_payload_kg + s.receiver_payload_kg + wl.internals()["spilled_kg"]


def test_tipped_gently_the_clinging_share_stays_in_the_bucket(machine: MachineParams) -> None:
    wl, _ = _at_receiver(machine, 0.05)
    clinging = 0.05 * LOAD_KG
    _tip_gently(wl)
    assert _bucket(wl) == pytest.approx(clinging, rel=0.02)
    assert wl.internals()["stuck_kg"] == pytest.approx(clinging, rel=0.02)
    assert _conserved(wl) == pytest.approx(LOAD_KG)


def test_the_dump_stop_hit_releases_part_and_shaking_the_rest(machine: MachineParams) -> None:
    wl, _ = _at_receiver(machine, 0.05)
    clinging = 0.05 * LOAD_KG
    wl.step(C(throttle=1.0, tilt=-1.0), 2.5)  # on/off into the dump stop, held
    wl.step(C(throttle=1.0), 3.0)
    after_hit = _bucket(wl)
    # the stop stops the bucket within a step: part is torn loose, not all of it
    assert 0.2 * clinging < after_hit < 0.8 * clinging
    for _ in range(2):  # shake: roll back a little, dump into the stop again
        wl.step(C(throttle=1.0, tilt=1.0), 0.2)
        wl.step(C(throttle=1.0, tilt=-1.0), 0.4)
    wl.step(C(throttle=1.0), 1.0)
    assert _bucket(wl) < 0.1 * clinging
    s = wl.state()
    assert s.receiver_payload_kg > 0.99 * LOAD_KG  # over the body, all of it lands inside
    assert _conserved(wl) == pytest.approx(LOAD_KG)


def test_a_proportional_stop_releases_less_than_an_on_off_one(machine: MachineParams) -> None:
    kept = {}
    for hand in ("on_off", "proportional"):
        wl, _ = _at_receiver(machine, 0.05)
        if hand == "on_off":
            wl.step(C(throttle=1.0, tilt=-1.0), 2.5)
        else:  # the lever eased off as the bucket nears the stop: it arrives slowly
            _ramp_tilt(wl, 0.0, -1.0, 0.3)
            while wl.state().bucket_angle_deg > -30.0:
                wl.step(C(throttle=1.0, tilt=-1.0), TICK_S)
            _ramp_tilt(wl, -1.0, -0.1, 0.3)
            wl.step(C(throttle=1.0, tilt=-0.1), 3.0)
        wl.step(C(throttle=1.0), 3.0)
        kept[hand] = _bucket(wl)
    assert kept["on_off"] < 0.8 * kept["proportional"]


def test_jolts_with_the_bucket_rolled_back_release_nothing(machine: MachineParams) -> None:
    site = load_workplace(sets=["pile.sticky_fraction=0.05"])
    wl = WheelLoader(machine, site)
    wl.place(x=300.0, z=300.0, theta_deg=180.0, pin_height=1.0, bucket_angle_deg=30.0)
    wl.place(payload_kg=LOAD_KG)
    for _ in range(5):  # on/off tilt jolts, the bucket never tipped past its slide angle
        wl.step(C(throttle=1.0, tilt=1.0), 0.2)
        wl.step(C(throttle=1.0, tilt=-1.0), 0.2)
    assert wl.state().bucket_angle_deg > 0.0
    assert _bucket(wl) == LOAD_KG
    assert wl.internals()["stuck_kg"] == pytest.approx(0.05 * LOAD_KG)


def test_without_sticky_material_tipping_empties_the_bucket(machine: MachineParams) -> None:
    wl, _ = _at_receiver(machine, 0.0)
    _tip_gently(wl)
    assert _bucket(wl) == 0.0
    assert wl.state().receiver_payload_kg == pytest.approx(LOAD_KG)


def test_clinging_material_is_carried_back_into_the_next_fill(machine: MachineParams) -> None:
    """What stays in the bucket takes room from the next fill: a fill after a gentle
    tip holds no more than the heaped capacity in all."""
    wl, site = _at_receiver(machine, 0.1)
    _tip_gently(wl)
    carried = _bucket(wl)
    assert carried == pytest.approx(0.1 * LOAD_KG, rel=0.02)
    capacity = machine.bucket.heaped_capacity * site.pile_density
    wl.payload.fill(2.0 * capacity, capacity)
    assert _bucket(wl) == pytest.approx(capacity)
    assert wl.internals()["stuck_kg"] == pytest.approx(carried + 0.1 * (capacity - carried))


def test_sticky_fraction_out_of_range_is_refused() -> None:
    with pytest.raises(ConfigError, match="sticky_fraction"):
        load_workplace(sets=["pile.sticky_fraction=1.5"])
    with pytest.raises(ConfigError, match="sticky_fraction"):
        load_workplace(sets=["pile.sticky_fraction=-0.1"])
