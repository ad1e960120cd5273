"""The plant ECU: a physical wheel loader behind the DBC (engine, torque converter,
transmission, driveline, articulated steering, working hydraulics, linkage, pile,
load receiver, payload, fuel)."""
