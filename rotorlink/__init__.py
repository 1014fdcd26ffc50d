"""rotorlink: the MAVLink protocol the rotor-health companion and its emulator both speak.

A package of its own, beside ``companion`` and ``sitl_sim``, because neither program
owns the protocol: the emulator must speak exactly what the service speaks, and
before this package existed it could only do so by importing the service. The name
is the project's protocol, not ``mavlink`` (pymavlink's modules and both programs'
``mavlink`` subpackages already use that word). Everything here is pure tables and
functions, no I/O beyond reading a key file; ``sitl_sim`` and ``companion`` both
import it, it imports neither.

Import the submodules directly (this package imports nothing eagerly):

``rotorlink.dialect``
    ``mavlink``: the generated MAVLink 2 dialect module (common + ESC_INFO 290 +
    ESC_STATUS 291 + ArduPilot's ESC_TELEMETRY_1_TO_4 11030); use it like
    ``pymavlink.dialects.v20.common``.
    ``new_codec(source_system, source_component) -> MAVLink``: a robust codec.
    The protocol constants of docs/INTERFACES.md: ``MODE_POSHOLD`` (16), ``MODE_LAND``
    (9), ``MODE_DIAG_HOVER`` (25), ``MODE_NAMES``, ``AUTOPILOT_COMPONENT_ID`` (1),
    ``COMPANION_COMPONENT_ID`` (191), ``MAV_CMD_USER_1`` (31010),
    ``ACTUATOR_GROUP_DIAG`` (3), ``FORCE_DISARM_MAGIC``, ``MAVLINK_MSG_ID_ESC_INFO`` /
    ``_ESC_STATUS``, ``ESC_INFO_CRC_EXTRA`` (251), ``ESC_STATUS_CRC_EXTRA`` (10),
    ``UNSIGNED_ALLOWED_IDS``.
``rotorlink.dialect_gen``
    The mavgen output (generated, committed, not linted).
``rotorlink.gen_dialect``
    ``python -m rotorlink.gen_dialect`` regenerates ``dialect_gen/rotorhealth.py``
    from ``rotorhealth.xml`` plus the installed pymavlink's common.xml.
``rotorlink.stacks``
    What each autopilot stack (generic, ArduPilot, PX4) means by its numbers: mode
    tables, hold / excite / landing modes, the DO_SET_MODE encoding.
``rotorlink.signing``
    The signing key file format and the signing clock: ``load_signing_key(path) ->
    bytes`` (32 raw bytes, or a passphrase -> SHA-256 as MAVProxy),
    ``key_from_passphrase(text)``, ``signing_timestamp(unix_s)``; they raise
    :class:`~rotorlink.signing.SigningKeyError`. The companion's link adapter
    (``companion.adapters.mavlink.signing``) builds its codec set-up on them.
"""
