"""The shared contracts of the SITL processes (docs/sitl-contracts.md).

``vfa.xml`` (MAVLink dialect) and ``vfa.proto`` (Zenoh payloads) are the sources; ``generated/``
holds the code generated from them (``python -m proto.generate``). The hand-written modules the
processes import: ``topics`` (key expressions, command limits), ``zenoh_session`` (sessions,
publishers), ``mavlink_link`` (ids, signing), ``schemas`` (MCAP schemas), ``scenario`` (scenario
files).
"""
