"""Firmware in the loop: the C kit generated from the DBC (:mod:`loaderbus.firmware.kit`)
and the virtual ECU host that runs host-compiled firmware on a bus
(:mod:`loaderbus.firmware.vecu`)."""
