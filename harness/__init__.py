"""Reusable test-and-bench tools: imported by ``tests/`` and ``benchmarks/`` alike.

A development package at the top of the repository, not part of the installed
product (``pyproject.toml`` packages only companion, rotorlink and sitl_sim): run
from the repository root (pytest puts it on ``sys.path``; the benchmarks do so
themselves). It imports the product, never ``tests`` or ``benchmarks``; the product
never imports it (``tests/test_import_boundaries.py``).

- :mod:`harness.relay`: :class:`~harness.relay.LossyRelay`, a seeded lossy UDP
  relay (loss, bursts, duplication, reordering, latency, jitter, cut/restore, rewrites).
- :mod:`harness.rewrite`: datagram rewrites for the relay (an ESC's telemetry dropping out,
  a tap recording which messages crossed).
- :mod:`harness.fuzz`: :class:`~harness.fuzz.MavFuzzer`, seeded MAVLink fuzz
  (garbage, broken frames, valid frames with absurd values) for either endpoint.
- :mod:`harness.mavclient`: :class:`~harness.mavclient.MavClient`, a pymavlink ground
  station on a real UDP socket, and ``free_udp_port()``, ``REPO``.
- :mod:`harness.flight`: the real emulator and the real companion CLI as subprocesses,
  wired through a relay, with a pymavlink ground station.
- :mod:`harness.mqtt_tap`: recording MQTT subscribers (``mqtt_subscribed``, async;
  :class:`~harness.mqtt_tap.MqttTap`, on its own thread).
- :mod:`harness.hover`: ``hover_inputs()``, the physics model's inputs of a vehicle holding
  its spot (the physics tests' and benchmarks' hover).
- :mod:`harness.real_sitl`: the real ArduCopter and PX4 SITLs (and their pytest fixtures),
  when their builds are installed.
- :mod:`harness.reference`: a reference commit's packages (``git archive`` into a
  temporary directory) and a benchmark script run on them in a subprocess, for
  benchmarks that compare this tree with a reference in one run.
"""
