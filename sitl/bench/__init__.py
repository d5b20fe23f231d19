"""The benchmarks of ``vfa-sitl bench`` (docs/performance.md, docs/security.md): in-process, the lockstep
processes, real time, campaigns, command floods and the link's attack figures (with the hostile frames of
``attack_frames``, which the link tests import)."""
