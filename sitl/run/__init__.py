"""Running a scenario: in-process (``inprocess``, the compiled stretches of ``compiled_loop``) or through the
real processes (``launcher``, the isolated ``session`` and its Zenoh ``router``), with the compiled kernels
made ready first (``jit``, ``warm_kernels``) on the gain table of ``gain_files``."""
