<?xml version="1.0"?>
<!--
  MAVLink dialect of the VFA SITL link (simulator <-> flight software).

  Source of truth for proto/generated/vfa_mavlink.py (regenerate with `python -m proto.generate`,
  never edit the generated file). common.xml, standard.xml and minimal.xml beside this file are
  unmodified copies of the definitions shipped with pymavlink 2.4.50 (pymavlink/dialects/v20/), kept
  in the repository so that the wire contract does not change with the installed pymavlink.

  Standard messages used on the link (see docs/sitl-contracts.md for the full contract):
    HEARTBEAT               both directions, 1 Hz.
    SYSTEM_TIME             simulator -> flight software, 1 Hz: time_unix_usec = wall clock,
                            time_boot_ms = simulation time in ms.
    HIL_ACTUATOR_CONTROLS   flight software -> simulator, one per VFA_SENSORS sample:
                            controls[VFA_ACTUATOR_INDEX_*] = the five absolute plant inputs
                            (d_ac, d_ao, d_ec, d_eo in rad, thrust in lbf; controls[5..15] = 0);
                            time_usec = VFA_SENSORS.sim_time_us of the sample it answers;
                            flags = HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP when that sample had
                            VFA_SENSOR_FLAGS_LOCKSTEP; mode = MAV_MODE_FLAG_HIL_ENABLED.
  Custom messages use ids 41000-41009, which no dialect shipped with pymavlink uses.
-->
<mavlink>
  <include>common.xml</include>
  <enums>
    <enum name="VFA_SENSOR_FLAGS" bitmask="true">
      <description>Flags of a VFA_SENSORS sample.</description>
      <entry value="1" name="VFA_SENSOR_FLAGS_LOCKSTEP">
        <description>The simulator runs in lockstep: it advances one control period only after the HIL_ACTUATOR_CONTROLS answering this sample arrives.</description>
      </entry>
      <entry value="2" name="VFA_SENSOR_FLAGS_RESEND">
        <description>Re-send of an earlier sample (same seq and sim_time_us) after the answer did not arrive in time; a receiver that already answered it re-sends its answer and does not run another control step.</description>
      </entry>
      <entry value="4" name="VFA_SENSOR_FLAGS_END_OF_RUN">
        <description>Last sample of the scenario: no further samples follow.</description>
      </entry>
    </enum>
    <enum name="VFA_ACTUATOR_INDEX">
      <description>Index of each plant input in HIL_ACTUATOR_CONTROLS.controls. Values are absolute (trim plus deviation), not normalised to -1..1.</description>
      <entry value="0" name="VFA_ACTUATOR_INDEX_D_AC">
        <description>Center aileron d_ac (rad).</description>
      </entry>
      <entry value="1" name="VFA_ACTUATOR_INDEX_D_AO">
        <description>Outer ailerons d_ao, both outer panels together (rad).</description>
      </entry>
      <entry value="2" name="VFA_ACTUATOR_INDEX_D_EC">
        <description>Center elevator d_ec (rad).</description>
      </entry>
      <entry value="3" name="VFA_ACTUATOR_INDEX_D_EO">
        <description>Outer elevators d_eo (rad).</description>
      </entry>
      <entry value="4" name="VFA_ACTUATOR_INDEX_THRUST">
        <description>Total thrust T (lbf).</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="41000" name="VFA_SENSORS">
      <description>One sample of the VFA sensor set (the outputs the controller measures: pitch rate, dihedral, vertical acceleration), simulator to flight software, once per control period. Every sample carries simulation time and a sequence number; the HIL_ACTUATOR_CONTROLS answering it echoes sim_time_us in time_usec.</description>
      <field type="uint64_t" name="sim_time_us" units="us">Simulation time of the sample, strictly increasing with seq.</field>
      <field type="uint32_t" name="seq">Sample sequence number, +1 per new sample, starting at 0; a re-send keeps the seq of the original.</field>
      <field type="float" name="q" units="rad/s">Pitch rate q.</field>
      <field type="float" name="eta" units="rad">Dihedral angle eta of the outer wings.</field>
      <field type="float" name="az">Vertical acceleration A_z, ft/s^2, positive down (short-period normal acceleration, deviation from trim, as defined in vfa-model.md).</field>
      <field type="uint8_t" name="flags" enum="VFA_SENSOR_FLAGS" display="bitmask">Sample flags.</field>
    </message>
    <message id="41001" name="VFA_SIM_CONFIG">
      <description>How the simulator runs, simulator to flight software at 1 Hz and before the first sample, so that the flight software can refuse a mismatched control period.</description>
      <field type="uint32_t" name="sample_period_us" units="us">Simulation time between two VFA_SENSORS samples (the control period the simulator expects).</field>
      <field type="float" name="speedup">Real-time pacing factor: simulation seconds per wall-clock second; 0 in lockstep (as fast as the flight software answers).</field>
      <field type="uint8_t" name="lockstep">1 if the simulator runs in lockstep, 0 if it is paced by the wall clock.</field>
      <field type="char[32]" name="scenario">Scenario name (file stem), NUL padded.</field>
    </message>
  </messages>
</mavlink>
