"""The phases of the cycle as small units, grouped by leg (:mod:`.loading` 0, 1, 1a;
:mod:`.outbound` 2-5a; :mod:`.emptying` 6 and FINISHED; :mod:`.returning` 7-10).

Each unit is one phase: its constructor is the phase's entry (its sub-state starts
there), ``act`` returns the controls and the event it sees. :data:`UNITS` maps every
phase but ``WAITING_FOR_MACHINE`` (where nothing acts) to its unit.
"""

from __future__ import annotations

from collections.abc import Mapping

from operator_ecu.legs.emptying import BucketEmptying, Finished, NoProgress
from operator_ecu.legs.loading import BucketFilling, Initialisation, TiltBack
from operator_ecu.legs.outbound import (
    LeavingBank,
    LiftAtReceiver,
    Retardation,
    Reversing,
    TowardsReceiver,
    TurnLimited,
)
from operator_ecu.legs.returning import (
    LeavingReceiver,
    RetardationAndReversing,
    RetardationAtBank,
    TowardsBank,
)
from operator_ecu.legs.unit import PhaseUnit
from operator_ecu.phases import Phase

UNITS: Mapping[Phase, type[PhaseUnit]] = {
    unit.phase: unit
    for unit in (
        Initialisation,
        BucketFilling,
        TiltBack,
        LeavingBank,
        TurnLimited,
        Retardation,
        Reversing,
        TowardsReceiver,
        LiftAtReceiver,
        BucketEmptying,
        LeavingReceiver,
        RetardationAndReversing,
        TowardsBank,
        RetardationAtBank,
        Finished,
        NoProgress,
    )
}

__all__ = ["UNITS", "PhaseUnit"]
