"""The service's I/O adapters: everything of the companion that touches the outside.

``companion/`` keeps the pure cores at its top (the diagnosis, the session state
machine, excitation, triggers, reports, trend and history test, the typed
telemetry reports; no sockets, no files, no event loop) and the wiring
(``cli.py``, ``service.py``, ``config.py``, ``demo.py``). What talks to the
world lives here, one module or package per outside thing:

``companion.adapters.mavlink``
    The MAVLink link (UDP / TCP / serial, signing set-up, the fast decoder, the
    in-memory link of the tests) and the vehicle proxy (``link/``, ``vehicle/``).
``companion.adapters.mqtt``
    The aiomqtt reporter.
``companion.adapters.history``
    The SQLite session history and baseline store (its records are
    :mod:`companion.history_records`, pure).
``companion.adapters.sdnotify``
    The systemd notify protocol and watchdog (a unix socket).
``companion.adapters.logsetup``
    journald-friendly logging on stderr.

Adapters may import the cores; the cores never import an adapter
(``tests/test_import_boundaries.py``). Import the submodules directly (this
package imports nothing eagerly).
"""
