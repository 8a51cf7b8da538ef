"""Log readers for ``companion retrain``: one module per log kind, turning a
recorded flight into the dataset's columns (world ENU, SI) with a report of
where each signal came from and which rows were dropped and why.

- :mod:`.csvlog`: the companion's own dataset CSV;
- :mod:`.tlog`: MAVLink telemetry logs, PX4's (and the companion's) and ArduPilot's;
- :mod:`.ulog`: PX4 ULogs from v1.6 to today's topic layout;
- :mod:`.dataflash`: ArduPilot DataFlash logs (``.bin``, text ``.log``);
- :mod:`.ardupilot`: ArduPilot's thrust model and its parameters, shared by the last two;
- :mod:`.airborne`: the rules that keep only the airborne part;
- :mod:`.signals`: resampling onto one time base;
- :mod:`.base`: the error, the per-log report, the NED->ENU step, the residual column;
- :mod:`.report`: the per-log lines of ``--report``.
"""
