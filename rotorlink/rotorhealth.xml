<?xml version="1.0"?>
<mavlink>
  <!--
    rotor-health dialect: MAVLink common (as bundled with the installed pymavlink)
    plus the two ESC messages that upstream common.xml defines but pymavlink's
    bundled copy lacks, plus ArduPilot's ESC_TELEMETRY_1_TO_4 and ESC_TELEMETRY_5_TO_8 (ardupilotmega.xml,
    ids 11030 and 11031, CRC_EXTRA 144 and 133), so that a real ArduPilot's ESC telemetry decodes. Field names, types, order and units follow upstream, so
    the CRC_EXTRA values (ESC_INFO 251, ESC_STATUS 10) interoperate with PX4,
    QGroundControl and MAVSDK.

    common.xml is not committed here: rotorlink/gen_dialect.py places
    the installed pymavlink's common.xml (and its includes) next to a copy of
    this file before running mavgen.
  -->
  <include>common.xml</include>
  <version>3</version>
  <dialect>0</dialect>
  <enums>
    <enum name="ESC_CONNECTION_TYPE">
      <description>How an ESC is connected to the flight controller.</description>
      <entry value="0" name="ESC_CONNECTION_TYPE_PPM">
        <description>PPM (PWM) ESC.</description>
      </entry>
      <entry value="1" name="ESC_CONNECTION_TYPE_SERIAL">
        <description>ESC on a serial bus.</description>
      </entry>
      <entry value="2" name="ESC_CONNECTION_TYPE_ONESHOT">
        <description>OneShot PPM ESC.</description>
      </entry>
      <entry value="3" name="ESC_CONNECTION_TYPE_I2C">
        <description>ESC on I2C.</description>
      </entry>
      <entry value="4" name="ESC_CONNECTION_TYPE_CAN">
        <description>ESC on a CAN bus.</description>
      </entry>
      <entry value="5" name="ESC_CONNECTION_TYPE_DSHOT">
        <description>DShot ESC.</description>
      </entry>
    </enum>
    <enum name="ESC_FAILURE_FLAGS" bitmask="true">
      <description>Failure conditions an ESC can report (bitmask).</description>
      <entry value="0" name="ESC_FAILURE_NONE">
        <description>No failure.</description>
      </entry>
      <entry value="1" name="ESC_FAILURE_OVER_CURRENT">
        <description>Current above its limit.</description>
      </entry>
      <entry value="2" name="ESC_FAILURE_OVER_VOLTAGE">
        <description>Voltage above its limit.</description>
      </entry>
      <entry value="4" name="ESC_FAILURE_OVER_TEMPERATURE">
        <description>Temperature above its limit.</description>
      </entry>
      <entry value="8" name="ESC_FAILURE_OVER_RPM">
        <description>Speed above its limit.</description>
      </entry>
      <entry value="16" name="ESC_FAILURE_INCONSISTENT_CMD">
        <description>Command inconsistent with the ESC state.</description>
      </entry>
      <entry value="32" name="ESC_FAILURE_MOTOR_STUCK">
        <description>Motor stuck.</description>
      </entry>
      <entry value="64" name="ESC_FAILURE_GENERIC">
        <description>Other ESC failure.</description>
      </entry>
    </enum>
  </enums>
  <messages>
    <message id="290" name="ESC_INFO">
      <description>Slow-rate ESC information (about 1 Hz); see ESC_STATUS for the fast data.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message (0, 4, 8, ...).</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (UNIX epoch or time since boot, told apart by magnitude).</field>
      <field type="uint16_t" name="counter">Number of data packets received from the ESCs.</field>
      <field type="uint8_t" name="count">Total number of ESCs over all messages of this type; entries past it are invalid.</field>
      <field type="uint8_t" name="connection_type" enum="ESC_CONNECTION_TYPE">Connection type of all ESCs.</field>
      <field type="uint8_t" name="info" display="bitmask">Online (bit set) or offline status per ESC.</field>
      <field type="uint16_t[4]" name="failure_flags" enum="ESC_FAILURE_FLAGS" display="bitmask">Failure flags per ESC.</field>
      <field type="uint32_t[4]" name="error_count">Errors reported by each ESC since boot.</field>
      <field type="int16_t[4]" name="temperature" units="cdegC" invalid="[INT16_MAX]">Temperature per ESC; INT16_MAX when not supplied.</field>
    </message>
    <message id="291" name="ESC_STATUS">
      <description>Fast-rate ESC telemetry, four ESCs per message.</description>
      <field type="uint8_t" name="index" instance="true">Index of the first ESC in this message (0, 4, 8, ...).</field>
      <field type="uint64_t" name="time_usec" units="us">Timestamp (UNIX epoch or time since boot, told apart by magnitude).</field>
      <field type="int32_t[4]" name="rpm" units="rpm">Reported motor speed per ESC.</field>
      <field type="float[4]" name="voltage" units="V">Voltage measured per ESC.</field>
      <field type="float[4]" name="current" units="A">Current measured per ESC.</field>
    </message>
    <message id="11030" name="ESC_TELEMETRY_1_TO_4">
      <description>ArduPilot's ESC telemetry for ESCs 1 to 4 (BLHeli-style data, no timestamp).</description>
      <field type="uint8_t[4]" name="temperature" units="degC">Temperature per ESC.</field>
      <field type="uint16_t[4]" name="voltage" units="cV">Voltage per ESC.</field>
      <field type="uint16_t[4]" name="current" units="cA">Current per ESC.</field>
      <field type="uint16_t[4]" name="totalcurrent" units="mAh">Charge drawn per ESC.</field>
      <field type="uint16_t[4]" name="rpm" units="rpm">Motor speed per ESC.</field>
      <field type="uint16_t[4]" name="count">Telemetry packets received per ESC (wraps at 65535).</field>
    </message>
    <message id="11031" name="ESC_TELEMETRY_5_TO_8">
      <description>ArduPilot's ESC telemetry for ESCs 5 to 8 (BLHeli-style data, no timestamp).</description>
      <field type="uint8_t[4]" name="temperature" units="degC">Temperature per ESC.</field>
      <field type="uint16_t[4]" name="voltage" units="cV">Voltage per ESC.</field>
      <field type="uint16_t[4]" name="current" units="cA">Current per ESC.</field>
      <field type="uint16_t[4]" name="totalcurrent" units="mAh">Charge drawn per ESC.</field>
      <field type="uint16_t[4]" name="rpm" units="rpm">Motor speed per ESC.</field>
      <field type="uint16_t[4]" name="count">Telemetry packets received per ESC (wraps at 65535).</field>
    </message>
  </messages>
</mavlink>
