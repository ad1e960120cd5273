"""FMI 2.0 co-simulation: the operator and the plant as FMUs, and any plant or operator
FMU behind the DBC (issue 16).

- :mod:`loaderbus.fmu.export`: ``loaderbus fmu export operator|plant`` (pythonfmu), the
  slave that runs inside the FMU being :mod:`loaderbus.fmu.slave`;
- :mod:`loaderbus.fmu.interface`: the FMU variables of the bus vectors, from the DBC;
- :mod:`loaderbus.fmu.units`: units and their conversion;
- :mod:`loaderbus.fmu.importer`: an FMU loaded with fmpy, checked before it runs;
- :mod:`loaderbus.fmu.mapping`: the mapping file between a foreign FMU and the DBC;
- :mod:`loaderbus.fmu.apps`: the ECU applications that step an FMU (``--fmu``);
- :mod:`loaderbus.fmu.loop`: two FMUs in a closed loop with fmpy (tests, bench).
"""
