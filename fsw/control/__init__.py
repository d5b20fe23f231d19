"""Runtime flight control: pure step functions (no I/O), seed eqs. (17)-(22), (35).

- `laws`: the continuous-time right-hand sides of the relative-degree-two (seed (17)-(22), (35))
  and relative-degree-one (seed ref. [14]) adaptive laws, with projection;
- `discrete`: exact zero-order-hold discretization of their linear parts, precomputed per
  gain-table point;
- `schedule`: bumpless interpolation of a gain table on measured eta;
- `adaptive_period`: the adaptive laws integrated over one control period at sub-steps;
- `flight_controller`: the controller the flight-software core runs at a fixed step
  (integrators, modes, limits, anti-windup, freeze/resume, failsafe), with typed telemetry;
- `watchdog`: the sensor-loss rule (hold, failsafe, recovery).

The gain table these read is ``fsw.gain_table`` (one contract: the loader returns the law classes
of ``laws``); the per-period flight-software logic around them is ``fsw.core``.
"""
