"""The companion's MAVLink layer.

Modules (import them directly; this package imports nothing eagerly):

``companion.mavlink.dialect``
    ``mavlink`` - the generated MAVLink 2 dialect module (common + ESC_INFO 290 +
    ESC_STATUS 291); ``new_codec(source_system, source_component)`` - a robust
    encoder/parser; CONTRACT constants (``MODE_POSHOLD``, ``MODE_DIAG_HOVER``,
    ``MODE_LAND``, ``COMPANION_COMPONENT_ID``, ``MAV_CMD_USER_1``,
    ``ACTUATOR_GROUP_DIAG``, ...).
``companion.mavlink.gen_dialect``
    regenerates ``dialect_gen/rotorhealth.py`` from ``rotorhealth.xml``.
"""
