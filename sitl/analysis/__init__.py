"""What is computed from runs: the tracking metrics and divergence rule (``metrics``), the seed's study
(``study``), the assumptions check, the continuous-time and ideal-parameter references, the robustness
map, the adaptation-rate sweep report and the floating-point platform fingerprint (``numerics``)."""
