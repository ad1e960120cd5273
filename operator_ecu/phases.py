"""The phases of the short loading cycle (paper §2 and §4, Fig. 8): the operator's states.

Each member's value is the DBC ``Phase`` value-table name that ``OPERATOR_STATUS``
carries. The table below says, for every state, the event that enters it and what the
operator does in it; the edges themselves are declared in :mod:`operator_ecu.transitions`
(drawn in ``docs/operator_fsm.md``), each phase is a unit in :mod:`operator_ecu.legs`.

====  =============================  ==========================================================
#     entered when                   operator actions
====  =============================  ==========================================================
0     start                          brake, neutral; lift/tilt to the start pose; engine speed
1     bucket at the pile face        kick-down, forward, throttle; lift and curl into the pile
1a    bucket full (or start full)    tilt the bucket fully back
2     bucket fully tilted back       reverse, throttle, full lift, steer to the Eq. 5 radius;
                                     follow the bearing line once beta = theta
2a    past the receiver, Eq. 8 r_c   as phase 2, evaluating Eq. 8-11; left when r_c is
      not achievable                 achievable again
3     estimation: remaining L        throttle off, articulation to zero, brake (lift on)
      suffices for the lift
4     speed low enough to shift      brakes off, forward, throttle, no lift until speed builds
5     speed > 0                      Eq. 8 steering (straight on while L_d < 0), lift to
                                     dump height, stop perpendicular at the receiver
5a    at the receiver, bucket low    hold, lift to dump height
6     at the receiver, bucket high   hold, throttle, lift and dump together
7     bucket emptied                 reverse, lower the bucket, steer to the Eq. 5 radius
                                     (mirrored), follow the bearing line once beta = theta
8     return path achievable, long   throttle off, articulation to zero, brake; forward
      enough for the lowering
9     speed > 0                      Eq. 8 steering (mirrored) to the bank, bucket to dig pose
10    near the bank                  throttle off, roll into the pile with the bucket flat
====  =============================  ==========================================================
"""

from __future__ import annotations

from enum import StrEnum


class Phase(StrEnum):
    """Operator state; the value is the DBC ``Phase`` value name."""

    P0_INITIALISATION = "P0_INITIALISATION"
    P1_BUCKET_FILLING = "P1_BUCKET_FILLING"
    P1A_TILT_BACK = "P1A_TILT_BACK"
    P2_LEAVING_BANK = "P2_LEAVING_BANK"
    P2A_TURN_LIMITED = "P2A_TURN_LIMITED"
    P3_RETARDATION = "P3_RETARDATION"
    P4_REVERSING = "P4_REVERSING"
    P5_TOWARDS_RECEIVER = "P5_TOWARDS_RECEIVER"
    P5A_LIFT_AT_RECEIVER = "P5A_LIFT_AT_RECEIVER"
    P6_BUCKET_EMPTYING = "P6_BUCKET_EMPTYING"
    P7_LEAVING_RECEIVER = "P7_LEAVING_RECEIVER"
    P8_RETARDATION_AND_REVERSING = "P8_RETARDATION_AND_REVERSING"
    P9_TOWARDS_BANK = "P9_TOWARDS_BANK"
    P10_RETARDATION_AT_BANK = "P10_RETARDATION_AT_BANK"
    WAITING_FOR_MACHINE = "WAITING_FOR_MACHINE"
    FINISHED = "FINISHED"
    NO_PROGRESS = "NO_PROGRESS"


#: Phases of the paper's cycle proper (0-6 with the intermediate phases).
PAPER_PHASES = (
    Phase.P0_INITIALISATION,
    Phase.P1A_TILT_BACK,
    Phase.P2_LEAVING_BANK,
    Phase.P2A_TURN_LIMITED,
    Phase.P3_RETARDATION,
    Phase.P4_REVERSING,
    Phase.P5_TOWARDS_RECEIVER,
    Phase.P5A_LIFT_AT_RECEIVER,
    Phase.P6_BUCKET_EMPTYING,
)

#: Phases driven in reverse towards a cusp (outbound and return legs).
REVERSING_LEG = (Phase.P2_LEAVING_BANK, Phase.P2A_TURN_LIMITED, Phase.P7_LEAVING_RECEIVER)
