"""BJM1 has no CRC: an impostor's BJM1 lowered a loaded bucket (issue 13). The plant now
obeys BJM1's levers only while they agree with their echo in the E2E-protected
MACHINE_CONTROLS; judged from the frames on the bus, against the same session without the
impostor (lock-step: bit for bit the same inputs)."""

from __future__ import annotations

import itertools

import can
import pytest
from helpers.dm1 import BusReader
from helpers.lockstep import operator_runner, plant_runner

from bus.codec import Packer, Parser
from dbc import contract, workplace
from dbc.diagnostics import Dtc
from dbc.signals import LeverAxis, checked_levers, controls_to_messages, lever_echo_step
from dbc.vectors import Controls
from dbc.workplace import Workplace
from plant_ecu.ecu import PlantApplication

DB = contract.load_database()
PERIOD_S = contract.tick_period_s(DB)
_channels = itertools.count()
#: The attack: ticks of "lift lever full forward" (lower) from an impostor, sent after each
#: of the operator's BJM1 so that it is the last one the plant receives before its tick.
ATTACK = range(700, 800)  # 14-16 s: the loaded machine on its way to the truck
END = 900


def _session(attack: bool) -> tuple[list[tuple[int, float]], list[tuple[int, set[int]]], int]:
    """(tick, bucket height) and (tick, DM1_IMPLEMENT SPNs) seen on the bus, and the BJM1
    frames of the impostor's the plant's parser took."""
    site = Workplace.from_values(workplace.load_values())
    channel = f"bjm1-impostor-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(4)]
    plant_bus, operator_bus, impostor, observer = buses
    lower = controls_to_messages(Controls(lift=-1.0))["BJM1"]
    forged = Packer(DB)
    parser = Parser(DB, ["IMPLEMENT_STATE", "DM1_IMPLEMENT"])
    reader = BusReader(parser, DB)
    heights: list[tuple[int, float]] = []
    dm1: list[tuple[int, set[int]]] = []
    try:
        plant = plant_runner(plant_bus, site)
        plant_app = plant.app
        assert isinstance(plant_app, PlantApplication)
        operator = operator_runner(operator_bus, site)
        for k in range(END):
            assert plant.step() and operator.step()
            if attack and k in ATTACK:
                impostor.send(forged.pack("BJM1", lower))
            while (msg := observer.recv(0.0)) is not None:
                name = reader.update(k * round(PERIOD_S * 1e9), msg)
                if name == "IMPLEMENT_STATE":
                    heights.append((k, float(parser.values(name)["BucketHeight"])))
                elif name == "DM1_IMPLEMENT":
                    dm1.append((k, {f.spn for f in reader.faults(name)}))
        taken = plant.parser.stats.messages["BJM1"]["accepted"] - END
    finally:
        for b in buses:
            b.shutdown()
    return heights, dm1, taken


def test_an_impostors_bjm1_moves_no_bucket_and_is_reported() -> None:
    calm_heights, calm_dm1, calm_taken = _session(attack=False)
    heights, dm1, taken = _session(attack=True)
    assert calm_taken <= 0 < taken  # the impostor's frames were good BJM1 frames, taken
    calm = dict(calm_heights)
    attacked = dict(heights)
    during = [k for k in attacked if ATTACK.start <= k <= ATTACK.stop + 5]
    assert calm[ATTACK.start] > 1.0, "the bucket was not raised: not a test of lowering it"
    # "lower fully" never lowers it: while BJM1 disagrees with its echo both levers are
    # held neutral, so the bucket holds where it was (the operator may be lifting it on
    # the approach meanwhile: that lift waits, it is not the impostor's to give)
    start = attacked[ATTACK.start]
    lowest = min(attacked[k] for k in during)
    assert lowest > start - 0.03, f"the impostor lowered the bucket by {start - lowest:.3f} m"
    held = [attacked[k] for k in during if k >= ATTACK.start + 5]
    assert max(held) - min(held) < 0.03, "the bucket moved while the levers were held"
    assert max(attacked[k] - calm[k] for k in during) < 0.03  # never above the operator's
    # BJM1_IMPLAUSIBLE in DM1_IMPLEMENT during the attack, never without it, cleared after
    bad = int(Dtc.BJM1_IMPLAUSIBLE)
    assert not [k for k, spns in calm_dm1 if bad in spns]
    flagged = [k for k, spns in dm1 if bad in spns]
    assert flagged and ATTACK.start < flagged[0] <= ATTACK.start + 10
    cleared = [k for k, spns in dm1 if k > ATTACK.stop and bad not in spns]
    assert cleared and cleared[0] <= ATTACK.stop + 10  # a watchdog timeout after, on the change
    assert not [k for k, spns in dm1 if k >= cleared[0] and bad in spns]


@pytest.mark.parametrize("lift", [-1.0, -0.37, 0.0, 0.5, 1.0])
@pytest.mark.parametrize("tilt", [-1.0, 0.0, 0.61])
def test_levers_that_agree_with_their_echo_are_taken_as_they_are(lift: float, tilt: float) -> None:
    sent = Controls(lift=lift, tilt=tilt)
    values = {name: dict(v) for name, v in controls_to_messages(sent).items()}
    frames = Packer(DB)
    parser = Parser(DB, ["MACHINE_CONTROLS", "BJM1"])
    for name in ("MACHINE_CONTROLS", "BJM1"):
        parser.update(0, frames.pack(name, values[name]))
    step = lever_echo_step(DB)
    assert step == pytest.approx(1 / 31, rel=1e-6)
    got = Controls(
        lift=LeverAxis("lift", "BJM1", "Y_Axis", "Back", "Forward", True).decode(
            parser.values("BJM1")
        ),
        tilt=LeverAxis("tilt", "BJM1", "X_Axis", "Left", "Right", True).decode(
            parser.values("BJM1")
        ),
    )
    checked, plausible = checked_levers(got, parser.values, step)
    assert plausible and checked == got
    # the same BJM1 with the lift lever 2 echo steps away: both levers neutral
    off = Controls(lift=max(-1.0, min(1.0, lift + (2.5 * step if lift < 0.5 else -2.5 * step))))
    wrong, plausible = checked_levers(Controls(lift=off.lift, tilt=got.tilt), parser.values, step)
    assert not plausible
    assert (wrong.lift, wrong.tilt) == (0.0, 0.0)
